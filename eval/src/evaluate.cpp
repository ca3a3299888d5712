#include "cider/eval/evaluate.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <numbers>

#include <tbb/parallel_for.h>

#include "cider/capture.h"
#include "cider/error.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/progress.h"
#include "cider/eval/budget.h"
#include "cider/eval/texel_map.h"
#include "cider/fit/model.h"
#include "cider/fit/samples_file.h"
#include "cider/fit/surface.h"
#include "cider/image_io.h"
#include "cider/integrator.h"
#include "cider/rng.h"
#include "cider/scene.h"

namespace cider::eval {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {
// How many texels of a fit have each status (fit/surface.h), for eval.json and the report.
json texel_status_counts(const fit::SurfaceFit& f) {
  json c = {{"ok", 0}, {"lobe_unobserved", 0}, {"poor_fit", 0}, {"underdetermined", 0}, {"too_few_samples", 0}};
  for (const fit::TexelFit& t : f.texels) c[fit::to_string(t.status)] = c[fit::to_string(t.status)].get<int>() + 1;
  return c;
}


// NaN-safe JSON number (nlohmann writes non-finite numbers as null, which is what we want
// for "no value"; this keeps that explicit).
json num(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

json split_json(const ImageError& fit, const ImageError& truth, int images) {
  return {{"images", images},
          {"values_scored", fit.values},
          {"psnr_db", num(fit.psnr_db())},
          {"psnr_truth_at_texels_db", num(truth.psnr_db())},
          {"relative_rmse_linear", num(fit.relative_rmse_linear())},
          {"relative_rmse_linear_truth_at_texels", num(truth.relative_rmse_linear())}};
}

// One comparison image kept for the report: the capture of a split whose scored pixels
// carry the most light (highlights and texture show best).
struct Comparison {
  double score = -1;
  int view = -1, capture = -1;
  std::string image;
  std::vector<float> captured, rendered, mask;  // tone-mapped RGB, RGB, and the scored mask
  double psnr = 0;
  // Whether a capture with this light is the better choice: brighter, or as bright and earlier,
  // so that the choice does not depend on the order the candidates come in (a merge's shards).
  bool beaten_by(double light, int other_capture) const {
    return light > score || (light == score && other_capture < capture);
  }
};

}  // namespace

ToneConvention tone_for(const Rig& rig, double white_level) {
  double imax = 0;
  for (double i : rig.lamp_intensities) imax = std::max(imax, i);
  if (!(imax > 0) || !(rig.lamp_arc_radius > 0)) throw Error(rig.source, "lamps need a positive intensity and arc radius");
  if (!(white_level > 0 && white_level <= 1)) throw Error("--white-level", "must be in (0, 1]");
  return ToneConvention::for_rig(imax, rig.lamp_arc_radius, white_level);
}

void write_npy(const std::string& path, const std::vector<size_t>& shape, const std::vector<float>& data) {
  std::string dims;
  size_t count = 1;
  for (size_t s : shape) {
    dims += std::to_string(s) + ", ";
    count *= s;
  }
  if (shape.size() > 1) dims.resize(dims.size() - 2);
  if (count != data.size()) throw Error(path, "npy shape does not match the data");
  std::string header = "{'descr': '<f4', 'fortran_order': False, 'shape': (" + dims + "), }";
  const size_t total = 10 + header.size() + 1;  // magic, version, length, header, newline
  header.append((64 - total % 64) % 64, ' ');
  header += '\n';
  const uint16_t len = uint16_t(header.size());
  std::string bytes("\x93NUMPY\x01\x00", 8);
  bytes.append(reinterpret_cast<const char*>(&len), 2);
  bytes += header;
  bytes.append(reinterpret_cast<const char*>(data.data()), data.size() * sizeof(float));
  write_file_atomic(path, bytes);
}

namespace {

// One samples file with its truth and oracles, shared by every fit made from it.
struct SamplesSet {
  std::string path;
  fit::SamplesFile sf;
  TexelTruth truth;
  std::vector<TexelCoverage> coverage;
  SampleErrors errors;
};

// A texel map rendered for every view (all maps by one Integrator, sharing the rays).
struct Render {
  std::unique_ptr<TexelMap> map;
  ViewResult view;
};

// A set of fitted texels and the pixels scored for it (of the current view).
struct Mask {
  std::vector<bool> valid;
  std::vector<uint8_t> scored;
  uint64_t scored_pixels = 0;
};

// A render scored over a mask: pooled per split, for the current view and its current image.
struct Score {
  int render = -1, mask = -1;
  ImageError split[2], view, image;
  ImageError view_split[2];  // the current view's part of split: added to it view by view
};

json to_json(const ImageError& e) { return json::array({e.sse, e.lin_sse, e.lin_ref, e.values}); }
ImageError image_error_from(const json& j) {
  ImageError e;
  e.sse = j.at(0).get<double>();
  e.lin_sse = j.at(1).get<double>();
  e.lin_ref = j.at(2).get<double>();
  e.values = j.at(3).get<uint64_t>();
  return e;
}

// Reads a float32 .npy array written by write_npy (its data only; the shape is the caller's).
std::vector<float> read_npy(const std::string& path, size_t count) {
  const std::string bytes = read_file(path);
  if (bytes.size() < 10 || bytes.compare(0, 6, "\x93NUMPY") != 0) throw Error(path, "is not a .npy file");
  const size_t header = 10 + size_t(uint8_t(bytes[8])) + (size_t(uint8_t(bytes[9])) << 8);
  if (bytes.size() != header + count * sizeof(float)) throw Error(path, "holds " + std::to_string(bytes.size()) +
                                                                     " bytes, not the " + std::to_string(count) + " floats expected");
  std::vector<float> v(count);
  std::memcpy(v.data(), bytes.data() + header, count * sizeof(float));
  return v;
}

// One fit (or the truth put into a fit's form) and its errors against the truth.
struct FitEval {
  std::string fit_dir, out_dir;
  const SamplesSet* samples = nullptr;
  fit::SurfaceFit fit;
  std::vector<bool> valid;  // texel fitted
  std::vector<double> brdf_rms, brdf_rel, obs_rel, rho_err, normal_err, seconds, evals;
  std::vector<double> rel_by_coverage[3];  // brdf_rel split by the texel's CoverageClass
  std::vector<std::vector<double>> c_err, logn_err;
  bool lobes_comparable = true;
  bool in_model_family = true;  // every scored texel's truth is of the fit's family
  std::string errors_csv;
  int render = -1, mask = -1, score = -1, ceiling_score = -1, reachable_score = -1;
  Comparison cmp[2];
  json per_view = json::array();
  // The error budget: each rung's score and the fit it scores (null for truth_at_points).
  struct Rung {
    const char* name;
    int score = -1;
    const FitEval* fit = nullptr;
    std::string note;
    bool fitted_to_samples = true;  // false for the truth rungs: no samples went into them
  };
  std::vector<Rung> rungs;
  int budget_mask = -1;
  std::string budget_note;
};

// Parameters against the truth at every fitted texel (eval.json "truth", texel_errors.csv).
// Without a BRDF truth (a subsurface plastic) only the normal error and the speed are scored;
// the BRDF columns stay empty. A truth of another family than the fit's (model mismatch) is
// scored by BRDF values; parameters compare only within one family.
void score_parameters(FitEval& e) {
  const fit::SamplesFile& sf = e.samples->sf;
  const TexelTruth& tt = e.samples->truth;
  const bool has_brdf = tt.has_brdf;
  e.c_err.assign(size_t(e.fit.model.lobes), {});
  e.logn_err.assign(size_t(e.fit.model.lobes), {});
  e.errors_csv =
      "texel_id,surface_id,u,v,status,samples,brdf_rmse,brdf_relative,brdf_relative_observed,rho_abs_error,"
      "normal_error_deg,sample_relative_rmse,lobe_coverage_min,coverage_class\n";
  for (size_t i = 0; i < sf.texels.size(); ++i) {
    const fit::TexelRecord& r = sf.texels[i];
    const fit::TexelFit& f = e.fit.texels[i];
    char oracle[96] = ",,";  // sample error, coverage: known wherever the truth is a BRDF
    if (has_brdf) {
      const double se = e.samples->errors.texel_relative_rmse[i];
      const TexelCoverage& c = e.samples->coverage[i];
      std::snprintf(oracle, sizeof oracle, "%s,%.6g,%s", std::isfinite(se) ? cider::fmt(se).c_str() : "", c.min_fraction,
                    to_string(c.cls));
    }
    char row[420];
    if (!e.valid[i]) {
      std::snprintf(row, sizeof row, "%llu,%d,%.6f,%.6f,%s,%zu,,,,,,%s\n", (unsigned long long)r.id, r.surface_id, r.uv[0],
                    r.uv[1], fit::to_string(f.status), f.samples, oracle);
      e.errors_csv += row;
      continue;
    }
    const double ne = angle_deg(fitted_normal(r, f.params), tt.normal[i]);
    e.normal_err.push_back(ne);
    e.seconds.push_back(f.run.seconds);
    e.evals.push_back(double(f.run.evaluations));
    if (!has_brdf) {
      e.lobes_comparable = false;
      std::snprintf(row, sizeof row, "%llu,%d,%.6f,%.6f,ok,%zu,,,,,%.9g,%s\n", (unsigned long long)r.id, r.surface_id,
                    r.uv[0], r.uv[1], f.samples, ne, oracle);
      e.errors_csv += row;
      continue;
    }
    const fit::Params truth = fit::Params::of(tt.brdf[i]);
    if (truth.family != f.params.family) e.in_model_family = false;
    fit::BrdfError be = fit::brdf_error(f.params, truth);
    double re = 0;
    for (int c = 0; c < 3; ++c) re += std::abs(f.params.rho_d[c] - truth.rho_d[c]) / 3;
    // BRDF error at the texel's own sample directions, where the data constrain the fit
    // (the fixed direction set also scores extrapolation to directions no camera saw).
    // The truth is evaluated in the true normal's frame (the samples' frame may be perturbed).
    double obs_se = 0, obs_ref = 0;
    {
      const fit::TexelData td = sf.texel(i);
      const TexelFrames frames(sf, tt, i);
      for (size_t j = 0; j < td.size(); ++j) {
        const double wi[3] = {td.wix[j], td.wiy[j], td.wiz[j]}, wo[3] = {td.wox[j], td.woy[j], td.woz[j]};
        const Vec3 wi_t = frames.to_true({wi[0], wi[1], wi[2]}), wo_t = frames.to_true({wo[0], wo[1], wo[2]});
        const double wit[3] = {wi_t.x, wi_t.y, wi_t.z}, wot[3] = {wo_t.x, wo_t.y, wo_t.z};
        auto ff = fit::eval_brdf(f.params, wi, wo);
        auto ft = fit::eval_brdf(truth, wit, wot);
        for (int q = 0; q < 3; ++q) {
          obs_se += (ff[q] - ft[q]) * (ff[q] - ft[q]);
          obs_ref += ft[q] * ft[q];
        }
      }
    }
    const double obs = obs_ref > 0 ? std::sqrt(obs_se / obs_ref) : 0.0;
    e.obs_rel.push_back(obs);
    e.brdf_rms.push_back(be.rms);
    e.brdf_rel.push_back(be.relative);
    e.rel_by_coverage[int(e.samples->coverage[i].cls)].push_back(be.relative);
    e.rho_err.push_back(re);
    if (truth.family != f.params.family || f.params.family != e.fit.model.family ||
        truth.lobe_count != f.params.lobe_count) {
      e.lobes_comparable = false;
    } else if (truth.family == Family::Microfacet) {
      e.c_err[0].push_back(glm::length(f.params.f0 - truth.f0));  // the specular lobe: F0 and alpha
      e.logn_err[0].push_back(std::abs(std::log(f.params.alpha / truth.alpha)));
    } else {
      // Lobes are matched by sharpness (ascending n): the model is symmetric in lobe order.
      auto order = [](const fit::Params& p) {
        std::vector<int> ix(size_t(p.lobe_count));
        for (int k = 0; k < p.lobe_count; ++k) ix[size_t(k)] = k;
        std::sort(ix.begin(), ix.end(), [&](int a, int b) { return p.lobes[a].n < p.lobes[b].n; });
        return ix;
      };
      auto of = order(f.params), ot = order(truth);
      for (int k = 0; k < truth.lobe_count; ++k) {
        const LafortuneLobe &a = f.params.lobes[of[size_t(k)]], &b = truth.lobes[ot[size_t(k)]];
        e.c_err[size_t(k)].push_back(
            std::sqrt((a.cx - b.cx) * (a.cx - b.cx) + (a.cy - b.cy) * (a.cy - b.cy) + (a.cz - b.cz) * (a.cz - b.cz)));
        e.logn_err[size_t(k)].push_back(std::abs(std::log(a.n / b.n)));
      }
    }
    std::snprintf(row, sizeof row, "%llu,%d,%.6f,%.6f,ok,%zu,%.9g,%.9g,%.9g,%.9g,%.9g,%s\n", (unsigned long long)r.id,
                  r.surface_id, r.uv[0], r.uv[1], f.samples, be.rms, be.relative, obs, re, ne, oracle);
    e.errors_csv += row;
  }
}

// The truth in a fit's form, for the truth_at_texels rung: each texel's true BRDF and, for a
// model that estimates normals, the true texel normal (else the mesh normal) as the normal
// offset a fit would hold, so that it renders through exactly the path of a fitted map.
fit::SurfaceFit truth_as_fit(const SamplesSet& s, const std::vector<bool>& valid, bool normals) {
  fit::SurfaceFit f;
  f.model.normals = normals;
  f.model.lobes = 1;
  const bool mesh_differs = s.sf.header.contains("mesh_normals");
  const std::vector<Vec3> mesh = mesh_normals(s.sf);
  for (size_t i = 0; i < s.sf.texels.size(); ++i) {
    const fit::TexelRecord& r = s.sf.texels[i];
    fit::TexelFit t;
    t.id = r.id;
    t.samples = r.count;
    t.status = valid[i] ? fit::TexelStatus::Ok : fit::TexelStatus::TooFewSamples;
    t.params = fit::Params::of(s.truth.brdf[i]);
    f.model.lobes = std::max(f.model.lobes, t.params.lobe_count);
    if (i == 0) f.model.family = t.params.family;
    // Without normal noise the record's normal is the mesh normal: a zero offset, as a fit has.
    if (normals || mesh_differs) {
      const Vec3 l = texel_frame(r).to_local(normals ? s.truth.normal[i] : mesh[i]);
      t.params.normal_a = l.x / l.z;
      t.params.normal_b = l.y / l.z;
    }
    f.texels.push_back(t);
  }
  return f;
}

json coverage_split(const FitEval& e) {
  json out = json::object();
  for (int c = 0; c < 3; ++c) {
    const Distribution d = Distribution::of(e.rel_by_coverage[c]);
    out[to_string(CoverageClass(c))] = {{"texels", d.count}, {"median", num(d.median)}, {"p90", num(d.p90)}};
  }
  return out;
}

// A rung's numbers: PSNR of its score, BRDF errors of its fit (0 for truth_at_points).
json rung_json(const FitEval::Rung& r, const Score& s) {
  json j = {{"psnr_train_db", num(s.split[0].psnr_db())}, {"psnr_heldout_db", num(s.split[1].psnr_db())},
            {"relative_rmse_linear_train", num(s.split[0].relative_rmse_linear())}};
  if (!r.fit) {
    j.update({{"brdf_relative_rmse", 0.0}, {"brdf_relative_rmse_observed", 0.0}, {"brdf_rmse", 0.0},
              {"rho_d_abs_error", 0.0}, {"normal_error_deg", 0.0}, {"sample_relative_rmse", nullptr}});
  } else {
    const FitEval& f = *r.fit;
    j.update({{"brdf_relative_rmse", num(Distribution::of(f.brdf_rel).median)},
              {"brdf_relative_rmse_observed", num(Distribution::of(f.obs_rel).median)},
              {"brdf_rmse", num(Distribution::of(f.brdf_rms).median)},
              {"rho_d_abs_error", num(Distribution::of(f.rho_err).median)},
              {"normal_error_deg", num(Distribution::of(f.normal_err).median)},
              {"brdf_relative_rmse_by_coverage", coverage_split(f)},
              {"sample_relative_rmse", r.fitted_to_samples ? f.samples->errors.summary.value("relative_rmse", json(nullptr))
                                                           : json(nullptr)}});
    if (!f.fit_dir.empty()) j["fit"] = f.fit_dir;
    if (r.fitted_to_samples) j["samples"] = f.samples->path;
  }
  if (!r.note.empty()) j["note"] = r.note;
  return j;
}

// What each rung substitutes, and the stage whose cost the drop to the next rung measures.
struct RungInfo {
  const char* name;
  const char* what;
  const char* cost_of;  // the drop from this rung to the next
};
constexpr RungInfo kRungs[] = {
    {"truth_at_points", "true BRDF of the point's texel, the scene's own shading frame at every point (normal map included)",
     "one normal per texel, shaded through the fitted-map path"},
    {"truth_at_texels", "true BRDF and true texel normal (mesh normal for models without normals) through the fitted-map path",
     "identifiability and optimiser (the method on exact samples)"},
    {"perfect_samples", "the method fitted to exact samples at the texel centres (true-camera directions)",
     "measurement and resampling (pixel integration, interpolation, interreflection, noise)"},
    {"true_cameras", "the method fitted to samples resampled with the true cameras", "camera calibration"},
    {"as_measured", "the method fitted to the pipeline's samples", ""}};

json budget_json(const FitEval& e, const std::vector<Score>& scores, const std::vector<Mask>& masks) {
  json rungs = json::object(), costs = json::array();
  std::string inverted;
  for (size_t k = 0; k < e.rungs.size(); ++k) {
    const Score& s = scores[size_t(e.rungs[k].score)];
    json j = rung_json(e.rungs[k], s);
    j["what"] = kRungs[k].what;
    rungs[kRungs[k].name] = j;
    if (k == 0) continue;
    const Score& up = scores[size_t(e.rungs[k - 1].score)];
    const double dt = up.split[0].psnr_db() - s.split[0].psnr_db(), dh = up.split[1].psnr_db() - s.split[1].psnr_db();
    costs.push_back({{"stage", kRungs[k - 1].cost_of}, {"from", kRungs[k - 1].name}, {"to", kRungs[k].name},
                     {"train_db", num(dt)}, {"heldout_db", num(dh)}});
    // Ordered: no rung above the one before it by more than kOrderSlackDb. Re-renders share
    // their random streams, but a DE fit moves by up to ~0.2 dB for any change of its samples
    // (docs/results.md), so smaller inversions are that, not a stage that helps.
    constexpr double kOrderSlackDb = 0.2;
    if ((std::isfinite(dt) && dt < -kOrderSlackDb) || (std::isfinite(dh) && dh < -kOrderSlackDb))
      inverted += std::string(inverted.empty() ? "" : "; ") + kRungs[k].name + " above " + kRungs[k - 1].name;
  }
  json out = {{"rungs", rungs},
              {"order", {"truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras", "as_measured"}},
              {"costs_db", costs},
              {"ordered", inverted.empty()},
              {"scored_pixels", masks[size_t(e.budget_mask)].scored_pixels},
              {"texels", size_t(std::count(masks[size_t(e.budget_mask)].valid.begin(),
                                           masks[size_t(e.budget_mask)].valid.end(), true))},
              {"note", "every rung scored over the same pixels: those whose texels every rung's fit fitted"}};
  if (!inverted.empty())
    out["order_note"] = inverted + ": a fit can absorb part of the error of the stage above it (for example light "
                                   "from interreflections or an irradiance error that exact samples lack), or the "
                                   "optimiser found a better optimum on one set of samples than on another";
  if (!e.budget_note.empty()) out["availability"] = e.budget_note;
  return out;
}

}  // namespace

json evaluate_fit(const std::string& capture_dir, const std::string& fit_dir, const EvalOptions& o) {
  if (o.out_dir.empty()) throw Error("eval", "no output folder given");
  return evaluate_fits(capture_dir, {FitToEvaluate{fit_dir, o.out_dir, {}}}, o).at(0);
}

std::vector<json> evaluate_fits(const std::string& capture_dir, const std::vector<std::string>& fit_dirs,
                                const std::vector<std::string>& out_dirs, const EvalOptions& o) {
  if (fit_dirs.empty() || fit_dirs.size() != out_dirs.size())
    throw Error("eval", "one output folder per fit expected");
  std::vector<FitToEvaluate> fits;
  for (size_t i = 0; i < fit_dirs.size(); ++i) fits.push_back({fit_dirs[i], out_dirs[i], {}});
  return evaluate_fits(capture_dir, fits, o);
}

namespace {

// One evaluation of several fits against one capture: the capture and its samples read once,
// every texel map (fits, truth at the texels, budget rungs) rendered in one geometry pass per
// view, every score taken against the same captured pixels.
class Evaluation {
 public:
  Evaluation(const std::string& capture_dir, const EvalOptions& o)
      : capture_dir_(capture_dir), o_(o), manifest_(load_manifest(capture_dir)),
        mpath_((fs::path(capture_dir) / "manifest.json").string()), files_(capture_dir, manifest_) {
    if (manifest_.value("status", "") != "complete")
      throw Error(mpath_, "the capture is incomplete: finish it with cider render --resume");
    rig_ = std::make_unique<Rig>(Rig::from_json(manifest_.at("rig"), mpath_));
    scene_ = Scene::load_gltf((fs::path(capture_dir) / manifest_.at("scene").at("file").get<std::string>()).string());
    tone_ = tone_for(*rig_, o.white_level);
  }

  // Reads the fits and their samples (each checked against the samples it claims).
  void load(const std::vector<FitToEvaluate>& to_eval) {
    for (const FitToEvaluate& t : to_eval)
      if (t.out_dir.empty()) throw Error("eval", "no output folder given for " + t.fit_dir);
    fit::SurfaceFit first = fit::read_surface_fit(to_eval[0].fit_dir);
    samples_path_ = o_.samples.empty() ? first.info.value("samples", "") : o_.samples;
    if (samples_path_.empty())
      throw Error((fs::path(to_eval[0].fit_dir) / "fit.json").string(), "names no samples file; pass one");
    main_samples_ = samples_set(samples_path_);
    for (size_t i = 0; i < to_eval.size(); ++i) {
      fits_.push_back(load_fit(to_eval[i].fit_dir, main_samples_, i == 0 ? std::move(first) : fit::SurfaceFit{}));
      fits_.back()->out_dir = to_eval[i].out_dir;
    }
    has_brdf_ = main_samples_->truth.has_brdf;
    render_ceiling_ = o_.truth_ceiling && has_brdf_;
  }

  // Scores each fit's parameters and decides the renders and scores it needs (its ceiling,
  // reachable and budget rungs).
  void plan(const std::vector<FitToEvaluate>& to_eval) {
    for (size_t i = 0; i < fits_.size(); ++i) {
      FitEval& e = *fits_[i];
      score_parameters(e);
      e.render = add_render(fitted_shading(sf(), e.fit));
      e.mask = mask_of(e.valid);
      e.score = score_of(e.render, e.mask);
      if (render_ceiling_) {
        e.ceiling_score = score_of(truth_at_points(e.valid), e.mask);
        e.reachable_score = score_of(truth_at_texels(e.valid, e.fit.model.normals)->render, e.mask);
      }
      if (to_eval[i].budget) plan_budget(e, *to_eval[i].budget);
    }
  }

  // Renders every view once and scores every render against its captures.
  void render_and_score() {
    RenderSettings rs = rig_->render;
    rs.ground_truth = false;
    std::vector<const ReflectanceOverride*> maps;
    std::vector<ViewResult*> views_out;
    for (Render& r : renders_) {
      maps.push_back(r.map.get());
      views_out.push_back(&r.view);
    }
    const Integrator integrator(*scene_, rs, maps);
    const json& views = manifest_.at("views");
    Progress line("eval", "view", views.size(), o_.progress);
    const bool sharded = !o_.shard.whole();
    std::map<int, std::pair<json, std::string>> from_shards;  // a merge: view -> (record, its file)
    if (!sharded) from_shards = shard_views();
    for (size_t vi = 0; vi < views.size(); ++vi) {
      const json& vj = views[vi];
      const int v = vj.at("view").get<int>();
      if (!o_.shard.covers(size_t(v))) continue;
      if (auto it = from_shards.find(v); it != from_shards.end()) {
        add_view(it->second.first, it->second.second);
        continue;
      }
      const PinholeCamera cam = camera_from_view(vj, mpath_);
      auto t0 = std::chrono::steady_clock::now();
      integrator.render_views(cam, rig_->lamps(vj.at("turntable").get<int>()), uint64_t(v), views_out);
      render_s_ += seconds_since(t0);
      auto ts0 = std::chrono::steady_clock::now();
      json record = score_view(vj, cam);
      add_view(record, "eval");
      if (sharded) shard_views_.push_back(std::move(record));
      score_s_ += seconds_since(ts0);
      line.update(double(vi + 1));
    }
    line.finish();
  }

  // eval.json of every fit, written into its folder with its comparison images and texel errors.
  std::vector<json> write_results() {
    std::vector<json> results;
    for (auto& fe : fits_) results.push_back(write_result(*fe));
    return results;
  }

  double seconds_load = 0, seconds_truth = 0;

 private:
  const fit::SamplesFile& sf() const { return main_samples_->sf; }

  // A samples file, read once with its truth and oracles.
  const SamplesSet* samples_set(const std::string& path) {
    for (const auto& s : sample_sets_)
      if (s->path == path) return s.get();
    auto s = std::make_unique<SamplesSet>();
    s->path = path;
    s->sf = fit::read_samples(path);
    if (s->sf.header.contains("capture_config_hash") &&
        s->sf.header["capture_config_hash"].get<std::string>() != manifest_.value("config_hash", ""))
      throw Error(path, "was resampled from another capture than " + capture_dir_);
    s->truth = texel_truth(s->sf, *scene_);
    s->coverage = coverage(s->sf, s->truth);
    s->errors = sample_errors(s->sf, s->truth);
    sample_sets_.push_back(std::move(s));
    return sample_sets_.back().get();
  }

  // A fit, checked against the samples it claims (its identity is (settings, samples bytes)).
  std::unique_ptr<FitEval> load_fit(const std::string& dir, const SamplesSet* s, fit::SurfaceFit read = {}) {
    auto e = std::make_unique<FitEval>();
    e->fit_dir = dir;
    e->fit = read.info.is_null() ? fit::read_surface_fit(dir) : std::move(read);
    e->samples = s;
    if (fit::fit_config_hash(e->fit.info.at("settings"), s->sf.content_hash) != e->fit.info.value("config_hash", ""))
      throw Error((fs::path(dir) / "fit.json").string(),
                  "was not made from " + s->path + " (config hash differs): refit, or pass the right samples");
    if (e->fit.texels.size() != s->sf.texels.size())
      throw Error((fs::path(dir) / "fit.json").string(), "holds another number of texels than " + s->path);
    e->valid.resize(s->sf.texels.size());
    for (size_t i = 0; i < e->valid.size(); ++i) e->valid[i] = fit::has_fit(e->fit.texels[i].status);
    return e;
  }

  int add_render(std::vector<TexelShading> shading) {
    Render r;
    r.map = std::make_unique<TexelMap>(sf(), std::move(shading), o_.texel_filter);
    renders_.push_back(std::move(r));
    return int(renders_.size() - 1);
  }
  int mask_of(const std::vector<bool>& valid) {
    for (size_t m = 0; m < masks_.size(); ++m)
      if (masks_[m].valid == valid) return int(m);
    masks_.push_back({valid, {}, 0});
    return int(masks_.size() - 1);
  }
  int score_of(int render, int mask) {
    for (size_t s = 0; s < scores_.size(); ++s)
      if (scores_[s].render == render && scores_[s].mask == mask) return int(s);
    Score s;
    s.render = render;
    s.mask = mask;
    scores_.push_back(s);
    return int(scores_.size() - 1);
  }
  // Renders of the truth, shared by every fit with the same fitted texels (and model class).
  int truth_at_points(const std::vector<bool>& valid) {
    for (const auto& [v, r] : at_points_)
      if (v == valid) return r;
    std::vector<TexelShading> shading = truth_shading(sf(), *scene_, valid);
    at_points_.push_back({valid, add_render(std::move(shading))});
    return at_points_.back().second;
  }
  const FitEval* truth_at_texels(const std::vector<bool>& valid, bool normals) {
    for (const auto& [v, n, f, r] : at_texels_)
      if (v == valid && n == normals) return f;
    auto e = std::make_unique<FitEval>();
    e->samples = main_samples_;
    e->fit = truth_as_fit(*main_samples_, valid, normals);
    e->valid = valid;
    score_parameters(*e);
    e->render = add_render(fitted_shading(sf(), e->fit));
    extra_.push_back(std::move(e));
    at_texels_.push_back({valid, normals, extra_.back().get(), extra_.back()->render});
    return extra_.back().get();
  }

  // The budget's rungs of fit e: its true-camera and perfect-samples fits and the truth.
  void plan_budget(FitEval& e, const BudgetFits& b) {
    if (!has_brdf_) {
      e.budget_note = "not available: the scene's material is a subsurface plastic (no exact samples, no true BRDF)";
      return;
    }
    if (b.perfect_fit.empty() || b.perfect_samples.empty()) throw Error("eval --budget", "no perfect-samples fit given");
    FitEval* tc = nullptr;
    if (!b.true_cameras_fit.empty()) {
      extra_.push_back(load_fit(b.true_cameras_fit, samples_set(b.true_cameras_samples)));
      tc = extra_.back().get();
      score_parameters(*tc);
    }
    extra_.push_back(load_fit(b.perfect_fit, samples_set(b.perfect_samples)));
    FitEval* pf = extra_.back().get();
    score_parameters(*pf);
    if (pf->samples->sf.texels.size() != sf().texels.size() || (tc && tc->samples->sf.texels.size() != sf().texels.size()))
      throw Error(b.perfect_samples, "holds other texels than " + samples_path_);
    // Every rung is scored over the texels every rung's fit fitted.
    std::vector<bool> both = e.valid;
    for (size_t t = 0; t < both.size(); ++t) both[t] = both[t] && pf->valid[t] && (!tc || tc->valid[t]);
    e.budget_mask = mask_of(both);
    const bool normals = e.fit.model.normals;
    const FitEval* tt = truth_at_texels(both, normals);
    pf->render = add_render(fitted_shading(pf->samples->sf, pf->fit));
    if (tc) tc->render = add_render(fitted_shading(tc->samples->sf, tc->fit));
    e.rungs = {{"truth_at_points", score_of(truth_at_points(both), e.budget_mask), nullptr, "", false},
               {"truth_at_texels", score_of(tt->render, e.budget_mask), tt,
                normals ? "true texel normals" : "mesh normals (the model does not estimate normals)", false},
               {"perfect_samples", score_of(pf->render, e.budget_mask), pf, ""},
               {"true_cameras", score_of(tc ? tc->render : e.render, e.budget_mask), tc ? tc : &e,
                tc ? "" : "the as-measured samples were resampled with the true cameras: the same fit"},
               {"as_measured", score_of(e.render, e.budget_mask), &e, ""}};
  }

  // Each pixel centre's texel (-1 background, -2 object without a texel in reach) from the
  // view's truth layers; every mask's scored pixels of this view.
  void mark_scored_pixels(const json& vj, const PinholeCamera& cam, json& record) {
    const std::string truth_path = files_.path(vj.at("truth").get<std::string>());
    const ExrImage gt = files_.exr(vj.at("truth").get<std::string>());
    const int W = cam.K.width, H = cam.K.height;
    if (gt.width != W || gt.height != H) throw Error(truth_path, "size does not match the view's camera");
    const int cm = gt.channel("mask"), cs = gt.channel("surface_id"), cpx = gt.channel("P.X"), cnx = gt.channel("N.X");
    if (cm < 0 || cs < 0 || cpx < 0 || cnx < 0) throw Error(truth_path, "lacks the mask, surface_id, P or N layers");
    const size_t nc = gt.channels.size(), np = size_t(W) * H;
    // (Every map holds the same texel sites, the samples file's, so any map's lookup serves.)
    std::vector<long> centre_texel(np, -1);
    uint64_t object_pixels = 0;
    for (size_t p = 0; p < np; ++p) {
      const float* px = &gt.pixels[p * nc];
      if (!(px[cm] > 0.5f)) continue;
      ++object_pixels;
      Vec3 pos(px[cpx], px[cpx + 1], px[cpx + 2]), n(px[cnx], px[cnx + 1], px[cnx + 2]);
      const long i = renders_[0].map->lookup_either_side(int(px[cs]), pos, n);
      centre_texel[p] = i >= 0 ? i : -2;
    }
    // A pixel is scored when its centre's texel was fitted and so were the texels of its
    // object neighbours' centres: its jittered samples may fall on an adjacent texel, and
    // an unfitted texel renders black.
    record["object_pixels"] = object_pixels;
    record["scored_pixels"] = json::array();
    for (Mask& m : masks_) {
      auto fitted = [&](size_t p) { return centre_texel[p] >= 0 && m.valid[size_t(centre_texel[p])]; };
      m.scored.assign(np, 0);
      uint64_t scored_pixels = 0;
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
          const size_t p = size_t(y) * W + x;
          if (!fitted(p)) continue;
          bool ok = true;
          for (int dy = -1; dy <= 1 && ok; ++dy)
            for (int dx = -1; dx <= 1 && ok; ++dx) {
              const int xx = x + dx, yy = y + dy;
              if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
              const size_t q = size_t(yy) * W + xx;
              ok = centre_texel[q] == -1 || fitted(q);  // background, or a fitted texel
            }
          m.scored[p] = ok;
          scored_pixels += ok;
        }
      record["scored_pixels"].push_back(scored_pixels);
    }
  }

  // One capture image of the view, checked and read as RGB.
  std::vector<float> read_capture(const CaptureId& id, int W, int H) const {
    const std::string path = files_.path(capture_image_name(id));
    const ExrImage img = files_.exr(capture_image_name(id));
    if (img.width != W || img.height != H) throw Error(path, "size does not match the view's camera");
    const int ch[3] = {img.channel("R"), img.channel("G"), img.channel("B")};
    if (ch[0] < 0 || ch[1] < 0 || ch[2] < 0) throw Error(path, "lacks R, G or B");
    const size_t inc = img.channels.size(), np = size_t(W) * H;
    std::vector<float> cap(3 * np);
    for (size_t p = 0; p < np; ++p)
      for (int q = 0; q < 3; ++q) {
        cap[3 * p + q] = img.pixels[p * inc + size_t(ch[q])];
        if (!std::isfinite(cap[3 * p + q]))
          throw Error(path, "NaN or Inf at pixel (" + std::to_string(p % W) + ", " + std::to_string(p / W) + ")");
      }
    return cap;
  }

  // The comparison image kept for the report: the capture of a split whose scored pixels
  // carry the most light (highlights and texture show best); the light once per mask.
  void keep_comparisons(int v, int k, const CaptureId& id, bool held, const std::vector<float>& cap) {
    const size_t np = cap.size() / 3;
    std::vector<double> light(masks_.size(), -1.0);
    for (auto& fe : fits_) {
      FitEval& e = *fe;
      const std::vector<uint8_t>& scored = masks_[size_t(e.mask)].scored;
      double& l = light[size_t(e.mask)];
      if (l < 0) {
        l = 0;
        for (size_t p = 0; p < np; ++p)
          if (scored[p])
            for (int q = 0; q < 3; ++q) l += tone_.tone(cap[3 * p + q]);
      }
      Comparison& cp = e.cmp[held];
      const int capture = v * rig_->lamps_per_view() + k;
      if (cp.beaten_by(l, capture)) {  // (a merge: a shard's may be in already)
        const std::vector<float>& rendered = renders_[size_t(e.render)].view.images[size_t(k)].rgb;
        cp.score = l;
        cp.view = v;
        cp.capture = capture;
        cp.image = capture_image_name(id);
        cp.psnr = scores_[size_t(e.score)].image.psnr_db();
        cp.captured.resize(3 * np);
        cp.rendered.resize(3 * np);
        cp.mask.assign(scored.begin(), scored.end());
        for (size_t i = 0; i < 3 * np; ++i) {
          cp.captured[i] = float(tone_.tone(cap[i]));
          cp.rendered[i] = float(tone_.tone(rendered[i]));
        }
      }
    }
  }

  // Scores every render of the view (already rendered) against each of its captures; returns
  // the view's record (what add_view adds to the totals; a shard's record holds one per view).
  json score_view(const json& vj, const PinholeCamera& cam) {
    const int v = vj.at("view").get<int>(), t = vj.at("turntable").get<int>(), c = vj.at("camera").get<int>();
    const int n_el = int(rig_->lamp_elevations.size()), per_view = rig_->lamps_per_view();
    json record = {{"view", v}};
    mark_scored_pixels(vj, cam, record);
    const size_t np = size_t(cam.K.width) * cam.K.height;
    for (Score& s : scores_) s.view = s.view_split[0] = s.view_split[1] = ImageError{};
    // The view's captures are read and scored image by image in parallel (each image's error
    // summed in pixel order), then added up in image order: the same sums at any thread count.
    const size_t n_scores = scores_.size();
    std::vector<std::vector<float>> caps(static_cast<size_t>(per_view));
    std::vector<ImageError> image_errors(size_t(per_view) * n_scores);
    auto id_of = [&](int k) { return CaptureId{t, c, k / n_el, k % n_el}; };
    tbb::parallel_for(0, per_view, [&](int k) {
      caps[size_t(k)] = read_capture(id_of(k), cam.K.width, cam.K.height);
      const std::vector<float>& cap = caps[size_t(k)];
      for (size_t i = 0; i < n_scores; ++i) {
        const Score& s = scores_[i];
        const std::vector<uint8_t>& scored = masks_[size_t(s.mask)].scored;
        const std::vector<float>& rendered = renders_[size_t(s.render)].view.images[size_t(k)].rgb;
        ImageError& err = image_errors[size_t(k) * n_scores + i];
        for (size_t p = 0; p < np; ++p)
          if (scored[p])
            for (int q = 0; q < 3; ++q) err.add(rendered[3 * p + q], cap[3 * p + q], tone_);
      }
    });
    int held_images = 0;
    for (int k = 0; k < per_view; ++k) {
      const CaptureId id = id_of(k);
      const bool held = rig_->is_held_out(id);
      held_images += held;
      for (size_t i = 0; i < n_scores; ++i) {
        Score& s = scores_[i];
        const ImageError& err = image_errors[size_t(k) * n_scores + i];
        s.view_split[held] += err;
        s.view += err;
        s.image = err;
      }
      keep_comparisons(v, k, id, held, caps[size_t(k)]);
    }
    const char* split = held_images == 0 ? "train" : held_images == per_view ? "heldout" : "mixed";
    record["split_images"] = {per_view - held_images, held_images};
    record["scores"] = json::array();
    for (const Score& sc : scores_) record["scores"].push_back({to_json(sc.view_split[0]), to_json(sc.view_split[1])});
    record["per_view"] = json::array();
    for (auto& fe : fits_) {
      FitEval& e = *fe;
      record["per_view"].push_back({{"view", v}, {"turntable", t}, {"camera", c}, {"split", split},
                                    {"psnr_db", num(scores_[size_t(e.score)].view.psnr_db())},
                                    {"psnr_truth_at_texels_db", e.ceiling_score >= 0
                                                                    ? num(scores_[size_t(e.ceiling_score)].view.psnr_db())
                                                                    : json(nullptr)}});
    }
    return record;
  }

  // Adds a view's record to the totals: every view goes through here in view order, whether
  // scored now or by a shard, so a merged evaluation sums exactly as one process does.
  void add_view(const json& record, const std::string& source) {
    if (record.at("scores").size() != scores_.size() || record.at("per_view").size() != fits_.size() ||
        record.at("scored_pixels").size() != masks_.size())
      throw Error(source, "view " + record.at("view").dump() + " holds scores of another evaluation");
    object_pixels_ += record.at("object_pixels").get<uint64_t>();
    for (size_t m = 0; m < masks_.size(); ++m) masks_[m].scored_pixels += record["scored_pixels"][m].get<uint64_t>();
    for (int h = 0; h < 2; ++h) split_images_[h] += record["split_images"][h].get<int>();
    for (size_t i = 0; i < scores_.size(); ++i)
      for (int h = 0; h < 2; ++h) scores_[i].split[h] += image_error_from(record["scores"][i][h]);
    for (size_t f = 0; f < fits_.size(); ++f) fits_[f]->per_view.push_back(record["per_view"][f]);
  }

  // The comparison images of fit e (views/*.npy), returned as eval.json's list.
  json write_comparisons(const FitEval& e) const {
    fs::create_directories(fs::path(e.out_dir) / "views");
    json comparisons = json::array();
    const char* split_name[2] = {"train", "heldout"};
    for (int s = 0; s < 2; ++s) {
      const Comparison& cp = e.cmp[s];
      if (cp.view < 0) continue;
      const size_t W = size_t(rig_->intrinsics.width), H = size_t(rig_->intrinsics.height);
      const std::string base = std::string("views/") + split_name[s];
      write_npy((fs::path(e.out_dir) / (base + "_captured.npy")).string(), {H, W, 3}, cp.captured);
      write_npy((fs::path(e.out_dir) / (base + "_rendered.npy")).string(), {H, W, 3}, cp.rendered);
      write_npy((fs::path(e.out_dir) / (base + "_mask.npy")).string(), {H, W}, cp.mask);
      comparisons.push_back({{"split", split_name[s]}, {"view", cp.view}, {"capture", cp.capture}, {"image", cp.image},
                             {"psnr_db", num(cp.psnr)}, {"files", base + "_{captured,rendered,mask}.npy"}});
    }
    return comparisons;
  }

  json write_result(FitEval& e) const;

  // What the views of a shard were scored with: the capture, the options and every fit (the
  // evaluated ones, their budget rungs'). A merge takes only records of the same evaluation.
  std::string group_key() const {
    uint64_t h = hash_bytes(manifest_.value("config_hash", ""));
    h = hash_bytes(json{{"white_level", o_.white_level}, {"texel_filter", to_string(o_.texel_filter)},
                        {"truth_ceiling", o_.truth_ceiling}, {"samples", samples_path_}, {"scores", scores_.size()},
                        {"masks", masks_.size()}, {"renders", renders_.size()}}.dump(), h);
    for (const auto* list : {&fits_, &extra_})
      for (const auto& fe : *list)
        h = hash_bytes(fe->fit_dir + "\n" + fe->out_dir + "\n" +
                           (fe->fit.info.is_object() ? fe->fit.info.value("config_hash", "") : std::string("truth")), h);
    return hex16(h);
  }
  fs::path shard_record_path(const Shard& sh) const { return fs::path(fits_[0]->out_dir) / "shards" / sh.record_name("eval"); }
  // A fit's comparison images of the shard whose record is shards/STEM.json: shards/STEM/.
  static fs::path shard_npy_dir(const FitEval& e, const std::string& record_stem) {
    return fs::path(e.out_dir) / "shards" / record_stem;
  }
  static std::string shard_npy(const FitEval& e, const std::string& record_stem, int split, const char* what) {
    return (shard_npy_dir(e, record_stem) / (std::string(split ? "heldout" : "train") + "_" + what + ".npy")).string();
  }

 public:
  // A shard's views (EvalOptions::shard): their records, and each fit's comparison images
  // among them, for the merge. The npy files first, the record last: it names them.
  void write_shard_record(double seconds) const {
    const fs::path path = shard_record_path(o_.shard);
    const std::string stem = path.stem().string();
    fs::create_directories(path.parent_path());
    json cmps = json::array();
    for (const auto& fe : fits_) {
      json pair = json::array();
      for (int sp = 0; sp < 2; ++sp) {
        const Comparison& cp = fe->cmp[sp];
        if (cp.view < 0) {
          pair.push_back(nullptr);
          continue;
        }
        fs::create_directories(shard_npy_dir(*fe, stem));
        const size_t W = size_t(rig_->intrinsics.width), H = size_t(rig_->intrinsics.height);
        write_npy(shard_npy(*fe, stem, sp, "captured"), {H, W, 3}, cp.captured);
        write_npy(shard_npy(*fe, stem, sp, "rendered"), {H, W, 3}, cp.rendered);
        write_npy(shard_npy(*fe, stem, sp, "mask"), {H, W}, cp.mask);
        pair.push_back({{"score", cp.score}, {"view", cp.view}, {"capture", cp.capture}, {"image", cp.image},
                        {"psnr", num(cp.psnr)}});  // null: no scored pixel
      }
      cmps.push_back(pair);
    }
    const json record = {{"format", "cider-eval-shard"}, {"software", software_json()}, {"group", group_key()}, {"shard", o_.shard.to_string()},
                         {"views", shard_views_}, {"comparisons", cmps}, {"seconds", seconds},
                         {"peak_rss_mb", peak_memory_mb()},
                         {"render_s", render_s_}, {"score_s", score_s_}};
    write_file_atomic(path.string(), record.dump() + "\n");
  }

 private:
  // A merge: the views the shards of this evaluation scored (view -> record, its file); their
  // comparison images join the running choice (the brightest capture, the first on a tie).
  std::map<int, std::pair<json, std::string>> shard_views() {
    std::map<int, std::pair<json, std::string>> views;
    const std::string key = group_key();
    for (const fs::path& p : shard_record_files(fs::path(fits_[0]->out_dir) / "shards", "eval")) {
      const json r = json::parse(read_file(p.string()), nullptr, false);
      if (r.is_discarded() || !r.is_object() || r.value("format", "") != "cider-eval-shard")
        throw Error(p.string(), "is not an eval shard record; delete it and evaluate that shard again");
      if (r.value("group", "") != key) {
        std::fprintf(stderr, "eval: %s is a shard of another evaluation (other fits or options): not used\n",
                     p.string().c_str());
        continue;
      }
      for (const json& vr : r.at("views")) views[vr.at("view").get<int>()] = {vr, p.string()};
      const json& cmps = r.at("comparisons");
      for (size_t f = 0; f < fits_.size() && f < cmps.size(); ++f)
        for (int sp = 0; sp < 2; ++sp) {
          const json& c = cmps[f][sp];
          Comparison& cp = fits_[f]->cmp[sp];
          if (c.is_null()) continue;
          const double score = c.at("score").get<double>();
          const int capture = c.at("capture").get<int>();
          if (!cp.beaten_by(score, capture)) continue;
          const size_t np = size_t(rig_->intrinsics.width) * size_t(rig_->intrinsics.height);
          cp.score = score;
          cp.view = c.at("view").get<int>();
          cp.capture = capture;
          cp.image = c.at("image").get<std::string>();
          cp.psnr = c.at("psnr").is_null() ? std::numeric_limits<double>::quiet_NaN() : c["psnr"].get<double>();
          cp.captured = read_npy(shard_npy(*fits_[f], p.stem().string(), sp, "captured"), 3 * np);
          cp.rendered = read_npy(shard_npy(*fits_[f], p.stem().string(), sp, "rendered"), 3 * np);
          cp.mask = read_npy(shard_npy(*fits_[f], p.stem().string(), sp, "mask"), np);
        }
      shard_times_.push_back({{"shard", r.value("shard", "")}, {"seconds", r.value("seconds", 0.0)},
                              {"views", r.at("views").size()}, {"peak_rss_mb", r.value("peak_rss_mb", 0.0)}});
    }
    return views;
  }

  const std::string capture_dir_;
  const EvalOptions& o_;
  const json manifest_;
  const std::string mpath_;
  const CaptureFiles files_;  // every image read is checked against its record
  std::unique_ptr<Rig> rig_;
  std::unique_ptr<Scene> scene_;
  ToneConvention tone_;
  const std::chrono::steady_clock::time_point t_start_ = std::chrono::steady_clock::now();

  std::string samples_path_;
  const SamplesSet* main_samples_ = nullptr;
  bool has_brdf_ = false, render_ceiling_ = false;
  std::vector<std::unique_ptr<SamplesSet>> sample_sets_;
  std::vector<std::unique_ptr<FitEval>> fits_, extra_;  // evaluated fits; budget rungs' and truth's fits
  std::vector<Render> renders_;
  std::vector<Mask> masks_;
  std::vector<Score> scores_;
  std::vector<std::pair<std::vector<bool>, int>> at_points_;
  std::vector<std::tuple<std::vector<bool>, bool, FitEval*, int>> at_texels_;
  int split_images_[2] = {0, 0};
  uint64_t object_pixels_ = 0;
  double render_s_ = 0, score_s_ = 0;
  std::vector<json> shard_views_;        // a shard: its views' records
  json shard_times_ = json::array();     // a merge: the shards' own times
};

// Long because eval.json is written here as one literal, in the order docs/evaluation.md lists it.
json Evaluation::write_result(FitEval& e) const {
  const ImageError none[2];
  // Normal error applies where the resampler's normals are not the true ones.
  const bool normals_noisy = sf().header.contains("true_normals");
  const Mask& mk = masks_[size_t(e.mask)];
  const ImageError* ceiling = e.ceiling_score >= 0 ? scores_[size_t(e.ceiling_score)].split : none;
  const ImageError* reachable = e.reachable_score >= 0 ? scores_[size_t(e.reachable_score)].split : none;
  const Score& sc = scores_[size_t(e.score)];
  const json comparisons = write_comparisons(e);
  write_file_atomic((fs::path(e.out_dir) / "texel_errors.csv").string(), e.errors_csv);

  json lobes_json = json::array();
  if (e.lobes_comparable && e.fit.model.family == Family::Microfacet)
    lobes_json.push_back({{"lobe", 0}, {"matched_by", "the microfacet specular lobe"},
                          {"F0_abs_error", Distribution::of(e.c_err[0]).to_json()},
                          {"abs_log_alpha_error", Distribution::of(e.logn_err[0]).to_json()}});
  else if (e.lobes_comparable)
    for (int k = 0; k < e.fit.model.lobes; ++k)
      lobes_json.push_back({{"lobe", k}, {"matched_by", "ascending n"},
                            {"C_abs_error", Distribution::of(e.c_err[size_t(k)]).to_json()},
                            {"abs_log_n_error", Distribution::of(e.logn_err[size_t(k)]).to_json()}});
  const bool normals_apply = e.fit.model.normals || normals_noisy;
  const Distribution d_rms = Distribution::of(e.brdf_rms), d_rel = Distribution::of(e.brdf_rel),
                     d_obs = Distribution::of(e.obs_rel), d_norm = Distribution::of(e.normal_err),
                     d_sec = Distribution::of(e.seconds), d_evals = Distribution::of(e.evals);
  const json by_coverage = coverage_split(e);
  const json& settings = e.fit.info.at("settings");
  json coverage_counts = json::object();
  if (has_brdf_) {
    size_t counts[3] = {0, 0, 0};
    for (size_t i = 0; i < sf().texels.size(); ++i)
      if (e.valid[i]) ++counts[int(main_samples_->coverage[i].cls)];
    for (int c = 0; c < 3; ++c) coverage_counts[to_string(CoverageClass(c))] = counts[c];
  }
  json out = {
      {"format", "cider-eval"},
      {"format_version", 1},
      {"software", software_json()},
      {"capture", capture_dir_},
      {"capture_config_hash", manifest_.value("config_hash", "")},
      {"fit", e.fit_dir},
      {"fit_config_hash", e.fit.info.value("config_hash", "")},
      {"samples", samples_path_},
      {"atlas_resolution", sf().header.contains("texels") ? sf().header["texels"].value("atlas_resolution", 0) : 0},
      {"method", settings.value("method", "")},
      {"preset", settings.value("preset", "")},
      {"model", settings.at("model")},
      {"convention", tone_.to_json()},
      {"texel_filter", to_string(o_.texel_filter)},
      {"psnr", {{"train", split_json(sc.split[0], ceiling[0], split_images_[0])},
                {"heldout", split_json(sc.split[1], ceiling[1], split_images_[1])}}},
      {"psnr_reachable",
       {{"train_db", num(reachable[0].psnr_db())}, {"heldout_db", num(reachable[1].psnr_db())},
        {"what", "the truth_at_texels rung: true BRDF and (for models with normals) true normal per texel, through the "
                 "fitted-map path; what a fit of this model class can reach"}}},
      {"truth_ceiling_rendered", render_ceiling_},
      {"in_model_family", has_brdf_ && e.in_model_family},
      {"pixels", {{"object", object_pixels_}, {"scored", mk.scored_pixels},
                  {"scored_fraction", num(object_pixels_ ? double(mk.scored_pixels) / double(object_pixels_) : NAN)}}},
      {"per_view", e.per_view},
      {"comparisons", comparisons},
      {"samples_vs_truth", main_samples_->errors.summary},
      {"truth",
       {{"texels_scored", e.normal_err.size()},
        {"note", has_brdf_ ? (e.in_model_family ? "against the scene's BRDF parameters"
                                                  : "against the scene's BRDF, of another family than the fit's "
                                                    "(model mismatch): BRDF errors only, no parameter errors")
                           : "the scene's material is a subsurface plastic, not a BRDF: only normals "
                             "are scored against truth; BRDF and parameter errors are null"},
        {"texels", sf().texels.size()},
        {"brdf_rmse", d_rms.to_json()},
        {"brdf_relative_rmse", d_rel.to_json()},
        {"brdf_directions", fit::brdf_error_directions().size()},
        {"brdf_relative_rmse_observed", d_obs.to_json()},
        {"brdf_relative_rmse_observed_note", "at each texel's own sample directions, against the true BRDF there"},
        {"brdf_relative_rmse_by_coverage", by_coverage},
        {"coverage",
         {{"texels", coverage_counts},
          {"definition", "per true lobe, the largest value over the texel's samples as a fraction of the lobe's "
                         "peak; observed: every lobe >= " + cider::fmt(kObservedFraction) +
                             ", unobserved: some lobe < " + cider::fmt(kUnobservedFraction) + ", else weakly observed"}}},
        {"rho_d_abs_error", Distribution::of(e.rho_err).to_json()},
        {"lobes", e.lobes_comparable ? lobes_json
                                     : json("not compared: the fit has another family or lobe count than the truth")},
        {"normal_error_deg", d_norm.to_json()},
        {"normal_error_applies", normals_apply}}},
      {"speed",
       {{"fit_wall_s", e.fit.wall_seconds()},
        {"texels_fitted", e.normal_err.size()},
        {"texel_statuses", texel_status_counts(e.fit)},
        {"evaluations_per_texel", d_evals.to_json()},
        {"seconds_per_texel", d_sec.to_json()},
        {"seconds_per_texel_note", "per-texel wall time inside one worker thread"}}},
      {"summary",
       {{"psnr_train_db", num(sc.split[0].psnr_db())},
        {"psnr_heldout_db", num(sc.split[1].psnr_db())},
        {"psnr_train_truth_at_texels_db", num(ceiling[0].psnr_db())},
        {"psnr_heldout_truth_at_texels_db", num(ceiling[1].psnr_db())},
        {"psnr_train_reachable_db", num(reachable[0].psnr_db())},
        {"psnr_heldout_reachable_db", num(reachable[1].psnr_db())},
        {"brdf_rmse", num(d_rms.median)},
        {"brdf_relative_rmse", num(d_rel.median)},
        {"brdf_relative_rmse_p90", num(d_rel.p90)},
        {"brdf_relative_rmse_observed", num(d_obs.median)},
        {"brdf_relative_rmse_by_coverage", by_coverage},
        {"normal_error_deg", normals_apply ? num(d_norm.median) : json(nullptr)},
        {"fit_wall_s", e.fit.wall_seconds()},
        {"evals_per_texel", num(d_evals.mean)},
        {"seconds_per_texel", num(d_sec.median)},
        {"summary_note", "brdf_* and normal_error_deg are medians over fitted texels; evals_per_texel is the mean"}}},
      {"timings_s",
       {{"load", seconds_load}, {"truth_errors", seconds_truth}, {"render", render_s_},
        {"texel_maps_rendered", renders_.size()}, {"score", score_s_}, {"total", seconds_since(t_start_)},
        {"fits_evaluated_together", fits_.size()},
        {"note", "every stage is shared by the fits evaluated together; render: all texel maps (fits, truth "
                 "at the texels, budget rungs) from one geometry pass per view (the same camera and shadow "
                 "rays)"}}}};
  if (!shard_times_.empty()) out["timings_s"]["shards"] = shard_times_;
  if (!e.rungs.empty()) out["budget"] = budget_json(e, scores_, masks_);
  else if (!e.budget_note.empty()) out["budget"] = {{"availability", e.budget_note}};
  write_file_atomic((fs::path(e.out_dir) / "eval.json").string(), out.dump(2) + "\n");
  return out;
}

}  // namespace

std::vector<json> evaluate_fits(const std::string& capture_dir, const std::vector<FitToEvaluate>& to_eval,
                                const EvalOptions& o) {
  const auto t_start = std::chrono::steady_clock::now();
  if (to_eval.empty()) throw Error("eval", "no fit to evaluate");
  std::vector<std::unique_ptr<FolderLock>> locks;
  for (const FitToEvaluate& f : to_eval)
    if (!f.out_dir.empty()) locks.push_back(std::make_unique<FolderLock>(f.out_dir, !o.shard.whole(), "cider eval"));
  Evaluation ev(capture_dir, o);
  ev.load(to_eval);
  ev.seconds_load = seconds_since(t_start);
  const auto t_truth = std::chrono::steady_clock::now();
  ev.plan(to_eval);
  ev.seconds_truth = seconds_since(t_truth);
  ev.render_and_score();
  if (!o.shard.whole()) {  // its views only: a later evaluation without a shard merges
    ev.write_shard_record(seconds_since(t_start));
    return {};
  }
  return ev.write_results();
}

}  // namespace cider::eval
