#include "cider/eval/evaluate.h"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <numbers>

#include "cider/capture.h"
#include "cider/error.h"
#include "cider/files.h"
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

// Everything scored for one fit.
struct FitEval {
  std::string fit_dir, out_dir;
  fit::SurfaceFit fit;
  std::vector<bool> valid;  // texel fitted
  int group = 0;            // index of its ceiling group (fits with the same fitted texels)
  // Against the truth, per fitted texel.
  std::vector<double> brdf_rms, brdf_rel, obs_rel, rho_err, normal_err, seconds, evals;
  std::vector<std::vector<double>> c_err, logn_err;
  bool lobes_comparable = true;
  std::string errors_csv;
  // Re-rendering.
  std::unique_ptr<TexelMap> map;
  std::unique_ptr<Integrator> integrator;
  ViewResult view;
  ImageError split[2];
  Comparison cmp[2];
  json per_view = json::array();
  double render_s = 0;
};

// Fits with the same fitted texels share the scored pixels and the truth-at-texels ceiling.
struct CeilingGroup {
  std::vector<bool> valid;
  std::unique_ptr<TexelMap> map;  // the true reflectance at the texels
  std::unique_ptr<Integrator> integrator;
  ViewResult view;
  std::vector<uint8_t> scored;  // of the current view
  ImageError split[2], view_error;
  uint64_t scored_pixels = 0;
  double render_s = 0;
};

// Parameters against the truth at every fitted texel (eval.json "truth", texel_errors.csv).
// Outside the model family (`in_family` false: the truth is no Lafortune BRDF) only the
// normal error and the speed are scored; the BRDF columns stay empty.
void score_parameters(FitEval& e, const fit::SamplesFile& sf, const std::vector<TexelShading>& truth_maps,
                      const std::vector<Vec3>& normals_true, bool in_family) {
  e.c_err.assign(size_t(e.fit.model.lobes), {});
  e.logn_err.assign(size_t(e.fit.model.lobes), {});
  e.errors_csv =
      "texel_id,surface_id,u,v,status,samples,brdf_rmse,brdf_relative,brdf_relative_observed,rho_abs_error,normal_error_deg\n";
  for (size_t i = 0; i < sf.texels.size(); ++i) {
    const fit::TexelRecord& r = sf.texels[i];
    const fit::TexelFit& f = e.fit.texels[i];
    char row[320];
    if (!e.valid[i]) {
      std::snprintf(row, sizeof row, "%llu,%d,%.6f,%.6f,%s,%zu,,,,,\n", (unsigned long long)r.id, r.surface_id, r.uv[0],
                    r.uv[1], fit::to_string(f.status), f.samples);
      e.errors_csv += row;
      continue;
    }
    const double ne = angle_deg(fitted_normal(r, f.params), normals_true[i]);
    e.normal_err.push_back(ne);
    e.seconds.push_back(f.run.seconds);
    e.evals.push_back(double(f.run.evaluations));
    if (!in_family) {
      e.lobes_comparable = false;
      std::snprintf(row, sizeof row, "%llu,%d,%.6f,%.6f,ok,%zu,,,,,%.9g\n", (unsigned long long)r.id, r.surface_id,
                    r.uv[0], r.uv[1], f.samples, ne);
      e.errors_csv += row;
      continue;
    }
    fit::Params truth = to_params(truth_maps[i].brdf);
    fit::BrdfError be = fit::brdf_error(f.params, truth);
    double re = 0;
    for (int c = 0; c < 3; ++c) re += std::abs(f.params.rho[c] - truth.rho[c]) / 3;
    // BRDF error at the texel's own sample directions, where the data constrain the fit
    // (the fixed direction set also scores extrapolation to directions no camera saw).
    // The truth is evaluated in the true normal's frame (the samples' frame may be perturbed).
    double obs_se = 0, obs_ref = 0;
    {
      const fit::TexelData td = sf.texel(i);
      const Frame used = texel_frame(r);
      const Frame true_frame = Frame::from_normal_tangent(normals_true[i], used.t);
      for (size_t j = 0; j < td.size(); ++j) {
        const double wi[3] = {td.wix[j], td.wiy[j], td.wiz[j]}, wo[3] = {td.wox[j], td.woy[j], td.woz[j]};
        Vec3 wi_t = true_frame.to_local(used.to_world({wi[0], wi[1], wi[2]}));
        Vec3 wo_t = true_frame.to_local(used.to_world({wo[0], wo[1], wo[2]}));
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
    e.rho_err.push_back(re);
    if (truth.lobes != f.params.lobes) {
      e.lobes_comparable = false;
    } else {
      // Lobes are matched by sharpness (ascending n): the model is symmetric in lobe order.
      auto order = [](const fit::Params& p) {
        std::vector<int> ix(size_t(p.lobes));
        for (int k = 0; k < p.lobes; ++k) ix[size_t(k)] = k;
        std::sort(ix.begin(), ix.end(), [&](int a, int b) { return p.lobe[a].n < p.lobe[b].n; });
        return ix;
      };
      auto of = order(f.params), ot = order(truth);
      for (int k = 0; k < truth.lobes; ++k) {
        const fit::LobeParams &a = f.params.lobe[of[size_t(k)]], &b = truth.lobe[ot[size_t(k)]];
        e.c_err[size_t(k)].push_back(
            std::sqrt((a.cx - b.cx) * (a.cx - b.cx) + (a.cy - b.cy) * (a.cy - b.cy) + (a.cz - b.cz) * (a.cz - b.cz)));
        e.logn_err[size_t(k)].push_back(std::abs(std::log(a.n / b.n)));
      }
    }
    std::snprintf(row, sizeof row, "%llu,%d,%.6f,%.6f,ok,%zu,%.9g,%.9g,%.9g,%.9g,%.9g\n", (unsigned long long)r.id,
                  r.surface_id, r.uv[0], r.uv[1], f.samples, be.rms, be.relative, obs, re, ne);
    e.errors_csv += row;
  }
}

}  // namespace

json evaluate_fit(const std::string& capture_dir, const std::string& fit_dir, const EvalOptions& o) {
  if (o.out_dir.empty()) throw Error("eval", "no output folder given");
  return evaluate_fits(capture_dir, {fit_dir}, {o.out_dir}, o).at(0);
}

std::vector<json> evaluate_fits(const std::string& capture_dir, const std::vector<std::string>& fit_dirs,
                                const std::vector<std::string>& out_dirs, const EvalOptions& o) {
  const auto t_start = std::chrono::steady_clock::now();
  if (fit_dirs.empty() || fit_dirs.size() != out_dirs.size())
    throw Error("eval", "one output folder per fit expected");
  const json manifest = load_manifest(capture_dir);
  const std::string mpath = (fs::path(capture_dir) / "manifest.json").string();
  if (manifest.value("status", "") != "complete")
    throw Error(mpath, "the capture is incomplete: finish it with cider render --resume");
  const Rig rig = Rig::from_json(manifest.at("rig"), mpath);
  auto scene = Scene::load_gltf((fs::path(capture_dir) / manifest.at("scene").at("file").get<std::string>()).string());
  const ToneConvention tone = tone_for(rig, o.white_level);

  std::vector<FitEval> fits(fit_dirs.size());
  for (size_t i = 0; i < fits.size(); ++i) {
    if (out_dirs[i].empty()) throw Error("eval", "no output folder given for " + fit_dirs[i]);
    fits[i].fit_dir = fit_dirs[i];
    fits[i].out_dir = out_dirs[i];
    fits[i].fit = fit::read_surface_fit(fit_dirs[i]);
  }
  const std::string samples_path = o.samples.empty() ? fits[0].fit.info.value("samples", "") : o.samples;
  if (samples_path.empty()) throw Error((fs::path(fit_dirs[0]) / "fit.json").string(), "names no samples file; pass one");
  const fit::SamplesFile sf = fit::read_samples(samples_path);
  if (sf.header.contains("capture_config_hash") &&
      sf.header["capture_config_hash"].get<std::string>() != manifest.value("config_hash", ""))
    throw Error(samples_path, "was resampled from another capture than " + capture_dir);
  const double seconds_load = seconds_since(t_start);

  // Parameters against the truth; fits grouped by their fitted texels.
  const auto t_truth = std::chrono::steady_clock::now();
  const std::vector<Vec3> normals_true = true_normals(sf);
  // In the model's family when no texel lies on a plastic (subsurface) surface: only then
  // do parameter errors and the truth-at-texels ceiling mean something.
  bool in_family = true;
  for (const fit::TexelRecord& r : sf.texels)
    if (r.surface_id >= 0 && size_t(r.surface_id) < scene->meshes().size() &&
        scene->materials()[size_t(scene->meshes()[size_t(r.surface_id)].material)].plastic)
      in_family = false;
  const bool render_ceiling = o.truth_ceiling && in_family;
  const std::vector<TexelShading> truth_all = truth_shading(sf, *scene, std::vector<bool>(sf.texels.size(), true));
  std::vector<CeilingGroup> groups;
  RenderSettings rs = rig.render;
  rs.ground_truth = false;
  for (FitEval& e : fits) {
    // The fit's identity is (settings, samples bytes): refuse a fit of other samples.
    if (fit::fit_config_hash(e.fit.info.at("settings"), sf.content_hash) != e.fit.info.value("config_hash", ""))
      throw Error((fs::path(e.fit_dir) / "fit.json").string(),
                  "was not made from " + samples_path + " (config hash differs): refit, or pass the right samples");
    e.valid.resize(sf.texels.size());
    for (size_t i = 0; i < e.valid.size(); ++i) e.valid[i] = e.fit.texels[i].status == fit::TexelStatus::Ok;
    score_parameters(e, sf, truth_all, normals_true, in_family);
    e.map = std::make_unique<TexelMap>(sf, fitted_shading(sf, e.fit));
    e.integrator = std::make_unique<Integrator>(*scene, rs, e.map.get());
    size_t g = 0;
    while (g < groups.size() && groups[g].valid != e.valid) ++g;
    if (g == groups.size()) {
      CeilingGroup c;
      c.valid = e.valid;
      std::vector<TexelShading> shading = truth_all;
      for (size_t i = 0; i < shading.size(); ++i) shading[i].valid = e.valid[i];
      c.map = std::make_unique<TexelMap>(sf, std::move(shading));
      c.integrator = std::make_unique<Integrator>(*scene, rs, c.map.get());
      groups.push_back(std::move(c));
    }
    e.group = int(g);
  }
  // Normal error applies where the resampler's normals are not the true ones.
  const bool normals_noisy = sf.header.contains("true_normals");
  const double seconds_truth = seconds_since(t_truth);

  // Every view once: its truth layers and captures are read once, the ceiling rendered once
  // per group, each fit's re-render scored against the same captured pixels.
  const int n_el = int(rig.lamp_elevations.size()), per_view = rig.lamps_per_view();
  int split_images[2] = {0, 0};
  uint64_t object_pixels = 0;
  const bool show = o.progress && isatty(fileno(stderr));
  double score_s = 0;
  const json& views = manifest.at("views");
  for (size_t vi = 0; vi < views.size(); ++vi) {
    const json& vj = views[vi];
    const int v = vj.at("view").get<int>(), t = vj.at("turntable").get<int>(), c = vj.at("camera").get<int>();
    const PinholeCamera cam = camera_from_view(vj, mpath);
    const std::vector<Lamp> lamps = rig.lamps(t);
    for (FitEval& e : fits) {
      auto t0 = std::chrono::steady_clock::now();
      e.integrator->render_view(cam, lamps, uint64_t(v), e.view);
      e.render_s += seconds_since(t0);
    }
    if (render_ceiling)
      for (CeilingGroup& g : groups) {
        auto t0 = std::chrono::steady_clock::now();
        g.integrator->render_view(cam, lamps, uint64_t(v), g.view);
        g.render_s += seconds_since(t0);
      }

    auto ts0 = std::chrono::steady_clock::now();
    const std::string truth_path = (fs::path(capture_dir) / vj.at("truth").get<std::string>()).string();
    const ExrImage gt = read_exr(truth_path);
    const int W = cam.K.width, H = cam.K.height;
    if (gt.width != W || gt.height != H) throw Error(truth_path, "size does not match the view's camera");
    const int cm = gt.channel("mask"), cs = gt.channel("surface_id"), cpx = gt.channel("P.X"), cnx = gt.channel("N.X");
    if (cm < 0 || cs < 0 || cpx < 0 || cnx < 0) throw Error(truth_path, "lacks the mask, surface_id, P or N layers");
    const size_t nc = gt.channels.size(), np = size_t(W) * H;
    // Each pixel centre's texel: -1 background, -2 object without a texel in reach. (Every
    // map holds the same texel sites, the samples file's, so any map's lookup serves.)
    std::vector<long> centre_texel(np, -1);
    for (size_t p = 0; p < np; ++p) {
      const float* px = &gt.pixels[p * nc];
      if (!(px[cm] > 0.5f)) continue;
      ++object_pixels;
      Vec3 pos(px[cpx], px[cpx + 1], px[cpx + 2]), n(px[cnx], px[cnx + 1], px[cnx + 2]);
      const long i = groups[0].map->lookup_either_side(int(px[cs]), pos, n);
      centre_texel[p] = i >= 0 ? i : -2;
    }
    // A pixel is scored when its centre's texel was fitted and so were the texels of its
    // object neighbours' centres: its jittered samples may fall on an adjacent texel, and
    // an unfitted texel renders black.
    for (CeilingGroup& g : groups) {
      auto fitted = [&](size_t p) { return centre_texel[p] >= 0 && g.valid[size_t(centre_texel[p])]; };
      g.scored.assign(np, 0);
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
          g.scored[p] = ok;
          g.scored_pixels += ok;
        }
      g.view_error = ImageError{};
    }
    std::vector<ImageError> view_fit(fits.size());
    int held_images = 0;
    for (int k = 0; k < per_view; ++k) {
      const CaptureId id{t, c, k / n_el, k % n_el};
      const bool held = rig.is_held_out(id);
      held_images += held;
      ++split_images[held];
      const std::string path = (fs::path(capture_dir) / capture_image_name(id)).string();
      const ExrImage img = read_exr(path);
      if (img.width != W || img.height != H) throw Error(path, "size does not match the view's camera");
      const int ch[3] = {img.channel("R"), img.channel("G"), img.channel("B")};
      if (ch[0] < 0 || ch[1] < 0 || ch[2] < 0) throw Error(path, "lacks R, G or B");
      const size_t inc = img.channels.size();
      std::vector<float> cap(3 * np);
      for (size_t p = 0; p < np; ++p)
        for (int q = 0; q < 3; ++q) {
          cap[3 * p + q] = img.pixels[p * inc + size_t(ch[q])];
          if (!std::isfinite(cap[3 * p + q]))
            throw Error(path, "NaN or Inf at pixel (" + std::to_string(p % W) + ", " + std::to_string(p / W) + ")");
        }
      auto score = [&](const std::vector<uint8_t>& scored, const std::vector<float>& rendered, ImageError& e) {
        double light = 0;
        for (size_t p = 0; p < np; ++p)
          if (scored[p])
            for (int q = 0; q < 3; ++q) {
              e.add(rendered[3 * p + q], cap[3 * p + q], tone);
              light += tone.tone(cap[3 * p + q]);
            }
        return light;
      };
      if (render_ceiling)
        for (CeilingGroup& g : groups) {
          ImageError e;
          score(g.scored, g.view.images[size_t(k)].rgb, e);
          g.split[held] += e;
          g.view_error += e;
        }
      for (size_t f = 0; f < fits.size(); ++f) {
        FitEval& e = fits[f];
        const std::vector<uint8_t>& scored = groups[size_t(e.group)].scored;
        const std::vector<float>& rf = e.view.images[size_t(k)].rgb;
        ImageError err;
        const double light = score(scored, rf, err);
        e.split[held] += err;
        view_fit[f] += err;
        Comparison& cp = e.cmp[held];
        if (light > cp.score) {
          cp.score = light;
          cp.view = v;
          cp.capture = v * per_view + k;
          cp.image = capture_image_name(id);
          cp.psnr = err.psnr_db();
          cp.captured.resize(3 * np);
          cp.rendered.resize(3 * np);
          cp.mask.assign(scored.begin(), scored.end());
          for (size_t i = 0; i < 3 * np; ++i) {
            cp.captured[i] = float(tone.tone(cap[i]));
            cp.rendered[i] = float(tone.tone(rf[i]));
          }
        }
      }
    }
    score_s += seconds_since(ts0);
    const char* split = held_images == 0 ? "train" : held_images == per_view ? "heldout" : "mixed";
    for (size_t f = 0; f < fits.size(); ++f)
      fits[f].per_view.push_back({{"view", v}, {"turntable", t}, {"camera", c}, {"split", split},
                                  {"psnr_db", num(view_fit[f].psnr_db())},
                                  {"psnr_truth_at_texels_db", num(groups[size_t(fits[f].group)].view_error.psnr_db())}});
    if (show) {
      std::fprintf(stderr, "\r[eval] view %zu/%zu  %.0f s elapsed   ", vi + 1, views.size(), seconds_since(t_start));
      std::fflush(stderr);
    }
  }
  if (show) std::fprintf(stderr, "\n");

  std::vector<json> results;
  for (FitEval& e : fits) {
    const CeilingGroup& g = groups[size_t(e.group)];
    fs::create_directories(fs::path(e.out_dir) / "views");
    json comparisons = json::array();
    const char* split_name[2] = {"train", "heldout"};
    for (int s = 0; s < 2; ++s) {
      const Comparison& cp = e.cmp[s];
      if (cp.view < 0) continue;
      const size_t W = size_t(rig.intrinsics.width), H = size_t(rig.intrinsics.height);
      const std::string base = std::string("views/") + split_name[s];
      write_npy((fs::path(e.out_dir) / (base + "_captured.npy")).string(), {H, W, 3}, cp.captured);
      write_npy((fs::path(e.out_dir) / (base + "_rendered.npy")).string(), {H, W, 3}, cp.rendered);
      write_npy((fs::path(e.out_dir) / (base + "_mask.npy")).string(), {H, W}, cp.mask);
      comparisons.push_back({{"split", split_name[s]}, {"view", cp.view}, {"capture", cp.capture}, {"image", cp.image},
                             {"psnr_db", num(cp.psnr)}, {"files", base + "_{captured,rendered,mask}.npy"}});
    }
    write_file_atomic((fs::path(e.out_dir) / "texel_errors.csv").string(), e.errors_csv);

    json lobes_json = json::array();
    if (e.lobes_comparable)
      for (int k = 0; k < e.fit.model.lobes; ++k)
        lobes_json.push_back({{"lobe", k}, {"matched_by", "ascending n"},
                              {"C_abs_error", Distribution::of(e.c_err[size_t(k)]).to_json()},
                              {"abs_log_n_error", Distribution::of(e.logn_err[size_t(k)]).to_json()}});
    const bool normals_apply = e.fit.model.normals || normals_noisy;
    const Distribution d_rms = Distribution::of(e.brdf_rms), d_rel = Distribution::of(e.brdf_rel),
                       d_obs = Distribution::of(e.obs_rel), d_norm = Distribution::of(e.normal_err),
                       d_sec = Distribution::of(e.seconds), d_evals = Distribution::of(e.evals);
    const json& settings = e.fit.info.at("settings");
    json out = {
        {"format", "cider-eval"},
        {"format_version", 1},
        {"capture", capture_dir},
        {"capture_config_hash", manifest.value("config_hash", "")},
        {"fit", e.fit_dir},
        {"fit_config_hash", e.fit.info.value("config_hash", "")},
        {"samples", samples_path},
        {"atlas_resolution", sf.header.contains("texels") ? sf.header["texels"].value("atlas_resolution", 0) : 0},
        {"method", settings.value("method", "")},
        {"preset", settings.value("preset", "")},
        {"model", settings.at("model")},
        {"convention", tone.to_json()},
        {"psnr", {{"train", split_json(e.split[0], g.split[0], split_images[0])},
                  {"heldout", split_json(e.split[1], g.split[1], split_images[1])}}},
        {"truth_ceiling_rendered", render_ceiling},
        {"in_model_family", in_family},
        {"pixels", {{"object", object_pixels}, {"scored", g.scored_pixels},
                    {"scored_fraction", num(object_pixels ? double(g.scored_pixels) / double(object_pixels) : NAN)}}},
        {"per_view", e.per_view},
        {"comparisons", comparisons},
        {"truth",
         {{"texels_scored", e.normal_err.size()},
          {"note", in_family ? "against the scene's Lafortune parameters"
                             : "the scene's material is outside the model family (subsurface plastic): only normals "
                               "are scored against truth; BRDF and parameter errors are null"},
          {"texels", sf.texels.size()},
          {"brdf_rmse", d_rms.to_json()},
          {"brdf_relative_rmse", d_rel.to_json()},
          {"brdf_directions", fit::brdf_error_directions().size()},
          {"brdf_relative_rmse_observed", d_obs.to_json()},
          {"brdf_relative_rmse_observed_note", "at each texel's own sample directions, against the true BRDF there"},
          {"rho_d_abs_error", Distribution::of(e.rho_err).to_json()},
          {"lobes", e.lobes_comparable ? lobes_json : json("not compared: the fit has another lobe count than the truth")},
          {"normal_error_deg", d_norm.to_json()},
          {"normal_error_applies", normals_apply}}},
        {"speed",
         {{"fit_wall_s", e.fit.wall_seconds()},
          {"texels_fitted", e.normal_err.size()},
          {"evaluations_per_texel", d_evals.to_json()},
          {"seconds_per_texel", d_sec.to_json()},
          {"seconds_per_texel_note", "per-texel wall time inside one worker thread"}}},
        {"summary",
         {{"psnr_train_db", num(e.split[0].psnr_db())},
          {"psnr_heldout_db", num(e.split[1].psnr_db())},
          {"psnr_train_truth_at_texels_db", num(g.split[0].psnr_db())},
          {"psnr_heldout_truth_at_texels_db", num(g.split[1].psnr_db())},
          {"brdf_rmse", num(d_rms.median)},
          {"brdf_relative_rmse", num(d_rel.median)},
          {"brdf_relative_rmse_p90", num(d_rel.p90)},
          {"brdf_relative_rmse_observed", num(d_obs.median)},
          {"normal_error_deg", normals_apply ? num(d_norm.median) : json(nullptr)},
          {"fit_wall_s", e.fit.wall_seconds()},
          {"evals_per_texel", num(d_evals.mean)},
          {"seconds_per_texel", num(d_sec.median)},
          {"summary_note", "brdf_* and normal_error_deg are medians over fitted texels; evals_per_texel is the mean"}}},
        {"timings_s",
         {{"load", seconds_load}, {"truth_errors", seconds_truth}, {"render", e.render_s},
          {"render_truth_at_texels", g.render_s}, {"score", score_s}, {"total", seconds_since(t_start)},
          {"fits_evaluated_together", fits.size()},
          {"note", "load, truth_errors, score and total are shared by the fits evaluated together; the ceiling "
                   "render by the fits with the same fitted texels"}}}};
    write_file_atomic((fs::path(e.out_dir) / "eval.json").string(), out.dump(2) + "\n");
    results.push_back(std::move(out));
  }
  return results;
}

}  // namespace cider::eval
