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

json evaluate_fit(const std::string& capture_dir, const std::string& fit_dir, const EvalOptions& o) {
  const auto t_start = std::chrono::steady_clock::now();
  if (o.out_dir.empty()) throw Error("eval", "no output folder given");
  const json manifest = load_manifest(capture_dir);
  const std::string mpath = (fs::path(capture_dir) / "manifest.json").string();
  if (manifest.value("status", "") != "complete")
    throw Error(mpath, "the capture is incomplete: finish it with cider render --resume");
  const Rig rig = Rig::from_json(manifest.at("rig"), mpath);
  auto scene = Scene::load_gltf((fs::path(capture_dir) / manifest.at("scene").at("file").get<std::string>()).string());
  const ToneConvention tone = tone_for(rig, o.white_level);

  const fit::SurfaceFit fit = fit::read_surface_fit(fit_dir);
  const std::string fit_json = (fs::path(fit_dir) / "fit.json").string();
  const std::string samples_path = o.samples.empty() ? fit.info.value("samples", "") : o.samples;
  if (samples_path.empty()) throw Error(fit_json, "names no samples file; pass one");
  const fit::SamplesFile sf = fit::read_samples(samples_path);
  // The fit's identity is (settings, samples bytes): refuse a fit of other samples.
  if (fit::fit_config_hash(fit.info.at("settings"), sf.content_hash) != fit.info.value("config_hash", ""))
    throw Error(fit_json, "was not made from " + samples_path + " (config hash differs): refit, or pass the right samples");
  if (sf.header.contains("capture_config_hash") &&
      sf.header["capture_config_hash"].get<std::string>() != manifest.value("config_hash", ""))
    throw Error(samples_path, "was resampled from another capture than " + capture_dir);
  const double seconds_load = seconds_since(t_start);

  // Parameters against the truth, at every fitted texel.
  const auto t_truth = std::chrono::steady_clock::now();
  std::vector<bool> valid(sf.texels.size());
  for (size_t i = 0; i < valid.size(); ++i) valid[i] = fit.texels[i].status == fit::TexelStatus::Ok;
  std::vector<TexelShading> truth_maps = truth_shading(sf, *scene, valid);
  const std::vector<Vec3> normals_true = true_normals(sf);
  std::vector<double> brdf_rms, brdf_rel, obs_rel, rho_err, normal_err, seconds, evals;
  std::vector<std::vector<double>> c_err(size_t(fit.model.lobes)), logn_err(size_t(fit.model.lobes));
  bool lobes_comparable = true;
  std::string errors_csv =
      "texel_id,surface_id,u,v,status,samples,brdf_rmse,brdf_relative,brdf_relative_observed,rho_abs_error,normal_error_deg\n";
  for (size_t i = 0; i < sf.texels.size(); ++i) {
    const fit::TexelRecord& r = sf.texels[i];
    const fit::TexelFit& f = fit.texels[i];
    char row[320];
    if (!valid[i]) {
      std::snprintf(row, sizeof row, "%llu,%d,%.6f,%.6f,%s,%zu,,,,,\n", (unsigned long long)r.id, r.surface_id, r.uv[0],
                    r.uv[1], fit::to_string(f.status), f.samples);
      errors_csv += row;
      continue;
    }
    fit::Params truth = to_params(truth_maps[i].brdf);
    fit::BrdfError be = fit::brdf_error(f.params, truth);
    double re = 0;
    for (int c = 0; c < 3; ++c) re += std::abs(f.params.rho[c] - truth.rho[c]) / 3;
    double ne = angle_deg(fitted_normal(r, f.params), normals_true[i]);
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
    obs_rel.push_back(obs);
    brdf_rms.push_back(be.rms);
    brdf_rel.push_back(be.relative);
    rho_err.push_back(re);
    normal_err.push_back(ne);
    seconds.push_back(f.run.seconds);
    evals.push_back(double(f.run.evaluations));
    if (truth.lobes != f.params.lobes) {
      lobes_comparable = false;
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
        c_err[size_t(k)].push_back(std::sqrt((a.cx - b.cx) * (a.cx - b.cx) + (a.cy - b.cy) * (a.cy - b.cy) + (a.cz - b.cz) * (a.cz - b.cz)));
        logn_err[size_t(k)].push_back(std::abs(std::log(a.n / b.n)));
      }
    }
    std::snprintf(row, sizeof row, "%llu,%d,%.6f,%.6f,ok,%zu,%.9g,%.9g,%.9g,%.9g,%.9g\n", (unsigned long long)r.id,
                  r.surface_id, r.uv[0], r.uv[1], f.samples, be.rms, be.relative, obs, re, ne);
    errors_csv += row;
  }
  json lobes_json = json::array();
  if (lobes_comparable)
    for (int k = 0; k < fit.model.lobes; ++k)
      lobes_json.push_back({{"lobe", k}, {"matched_by", "ascending n"},
                            {"C_abs_error", Distribution::of(c_err[size_t(k)]).to_json()},
                            {"abs_log_n_error", Distribution::of(logn_err[size_t(k)]).to_json()}});
  const bool normals_apply = fit.model.normals || sf.header.value("normal_noise_deg", 0.0) > 0;
  const double seconds_truth = seconds_since(t_truth);

  // Re-render every capture with the fitted maps (and with the truth at the texels).
  TexelMap fitted_map(sf, fitted_shading(sf, fit)), truth_map(sf, truth_maps);
  RenderSettings rs = rig.render;
  rs.ground_truth = false;
  Integrator fitted_int(*scene, rs, &fitted_map), truth_int(*scene, rs, &truth_map);
  const int n_el = int(rig.lamp_elevations.size()), per_view = rig.lamps_per_view();
  ImageError split_fit[2], split_truth[2];
  int split_images[2] = {0, 0};
  Comparison cmp[2];
  json per_view_json = json::array();
  uint64_t object_pixels = 0, scored_pixels = 0;
  const bool show = o.progress && isatty(fileno(stderr));
  ViewResult fr, tr;
  double render_s = 0, score_s = 0;
  const json& views = manifest.at("views");
  for (size_t vi = 0; vi < views.size(); ++vi) {
    const json& vj = views[vi];
    const int v = vj.at("view").get<int>(), t = vj.at("turntable").get<int>(), c = vj.at("camera").get<int>();
    const PinholeCamera cam = camera_from_view(vj, mpath);
    const std::vector<Lamp> lamps = rig.lamps(t);
    auto tr0 = std::chrono::steady_clock::now();
    fitted_int.render_view(cam, lamps, uint64_t(v), fr);
    if (o.truth_ceiling) truth_int.render_view(cam, lamps, uint64_t(v), tr);
    render_s += seconds_since(tr0);

    auto ts0 = std::chrono::steady_clock::now();
    const std::string truth_path = (fs::path(capture_dir) / vj.at("truth").get<std::string>()).string();
    const ExrImage gt = read_exr(truth_path);
    const int W = cam.K.width, H = cam.K.height;
    if (gt.width != W || gt.height != H) throw Error(truth_path, "size does not match the view's camera");
    const int cm = gt.channel("mask"), cs = gt.channel("surface_id"), cpx = gt.channel("P.X"), cnx = gt.channel("N.X");
    if (cm < 0 || cs < 0 || cpx < 0 || cnx < 0) throw Error(truth_path, "lacks the mask, surface_id, P or N layers");
    const size_t nc = gt.channels.size(), np = size_t(W) * H;
    // A pixel is scored when its centre's texel was fitted and so were the texels of its
    // object neighbours' centres: its jittered samples may fall on an adjacent texel, and
    // an unfitted texel renders black.
    std::vector<int8_t> centre(np, -1);  // -1 background, 0 unfitted texel, 1 fitted
    for (size_t p = 0; p < np; ++p) {
      const float* px = &gt.pixels[p * nc];
      if (!(px[cm] > 0.5f)) continue;
      ++object_pixels;
      Vec3 pos(px[cpx], px[cpx + 1], px[cpx + 2]), n(px[cnx], px[cnx + 1], px[cnx + 2]);
      const long i = fitted_map.lookup_either_side(int(px[cs]), pos, n);
      centre[p] = i >= 0 && fitted_map.texels()[size_t(i)].valid;
    }
    std::vector<uint8_t> scored(np, 0);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const size_t p = size_t(y) * W + x;
        if (centre[p] != 1) continue;
        bool ok = true;
        for (int dy = -1; dy <= 1 && ok; ++dy)
          for (int dx = -1; dx <= 1 && ok; ++dx) {
            const int xx = x + dx, yy = y + dy;
            if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
            ok = centre[size_t(yy) * W + xx] != 0;
          }
        scored[p] = ok;
        scored_pixels += ok;
      }
    ImageError view_fit, view_truth;
    int held_images = 0;
    for (int k = 0; k < per_view; ++k) {
      const CaptureId id{t, c, k / n_el, k % n_el};
      const bool held = rig.is_held_out(id);
      held_images += held;
      const std::string path = (fs::path(capture_dir) / capture_image_name(id)).string();
      const ExrImage img = read_exr(path);
      if (img.width != W || img.height != H) throw Error(path, "size does not match the view's camera");
      const int ch[3] = {img.channel("R"), img.channel("G"), img.channel("B")};
      if (ch[0] < 0 || ch[1] < 0 || ch[2] < 0) throw Error(path, "lacks R, G or B");
      const size_t inc = img.channels.size();
      const std::vector<float>& rf = fr.images[size_t(k)].rgb;
      ImageError e_fit, e_truth;
      double light = 0;
      for (size_t p = 0; p < np; ++p) {
        for (int q = 0; q < 3; ++q) {
          float cap = img.pixels[p * inc + size_t(ch[q])];
          if (!std::isfinite(cap))
            throw Error(path, "NaN or Inf at pixel (" + std::to_string(p % W) + ", " + std::to_string(p / W) + ")");
          if (!scored[p]) continue;
          e_fit.add(rf[3 * p + q], cap, tone);
          if (o.truth_ceiling) e_truth.add(tr.images[size_t(k)].rgb[3 * p + q], cap, tone);
          light += tone.tone(cap);
        }
      }
      split_fit[held] += e_fit;
      split_truth[held] += e_truth;
      ++split_images[held];
      view_fit += e_fit;
      view_truth += e_truth;
      Comparison& cp = cmp[held];
      if (light > cp.score) {
        cp.score = light;
        cp.view = v;
        cp.capture = v * per_view + k;
        cp.image = capture_image_name(id);
        cp.psnr = e_fit.psnr_db();
        cp.captured.resize(3 * np);
        cp.rendered.resize(3 * np);
        cp.mask.resize(np);
        for (size_t p = 0; p < np; ++p) {
          cp.mask[p] = scored[p];
          for (int q = 0; q < 3; ++q) {
            cp.captured[3 * p + q] = float(tone.tone(img.pixels[p * inc + size_t(ch[q])]));
            cp.rendered[3 * p + q] = float(tone.tone(rf[3 * p + q]));
          }
        }
      }
    }
    score_s += seconds_since(ts0);
    const char* split = held_images == 0 ? "train" : held_images == per_view ? "heldout" : "mixed";
    per_view_json.push_back({{"view", v}, {"turntable", t}, {"camera", c}, {"split", split},
                             {"psnr_db", num(view_fit.psnr_db())}, {"psnr_truth_at_texels_db", num(view_truth.psnr_db())}});
    if (show) {
      std::fprintf(stderr, "\r[eval] view %zu/%zu  %.0f s elapsed   ", vi + 1, views.size(), seconds_since(t_start));
      std::fflush(stderr);
    }
  }
  if (show) std::fprintf(stderr, "\n");

  fs::create_directories(fs::path(o.out_dir) / "views");
  json comparisons = json::array();
  const char* split_name[2] = {"train", "heldout"};
  for (int s = 0; s < 2; ++s) {
    const Comparison& cp = cmp[s];
    if (cp.view < 0) continue;
    const size_t W = size_t(rig.intrinsics.width), H = size_t(rig.intrinsics.height);
    const std::string base = std::string("views/") + split_name[s];
    write_npy((fs::path(o.out_dir) / (base + "_captured.npy")).string(), {H, W, 3}, cp.captured);
    write_npy((fs::path(o.out_dir) / (base + "_rendered.npy")).string(), {H, W, 3}, cp.rendered);
    write_npy((fs::path(o.out_dir) / (base + "_mask.npy")).string(), {H, W}, cp.mask);
    comparisons.push_back({{"split", split_name[s]}, {"view", cp.view}, {"capture", cp.capture}, {"image", cp.image},
                           {"psnr_db", num(cp.psnr)}, {"files", base + "_{captured,rendered,mask}.npy"}});
  }
  write_file_atomic((fs::path(o.out_dir) / "texel_errors.csv").string(), errors_csv);

  const Distribution d_rms = Distribution::of(brdf_rms), d_rel = Distribution::of(brdf_rel),
                     d_obs = Distribution::of(obs_rel), d_norm = Distribution::of(normal_err),
                     d_sec = Distribution::of(seconds), d_evals = Distribution::of(evals);
  const json& settings = fit.info.at("settings");
  json out = {
      {"format", "cider-eval"},
      {"format_version", 1},
      {"capture", capture_dir},
      {"capture_config_hash", manifest.value("config_hash", "")},
      {"fit", fit_dir},
      {"fit_config_hash", fit.info.value("config_hash", "")},
      {"samples", samples_path},
      {"atlas_resolution", sf.header.contains("texels") ? sf.header["texels"].value("atlas_resolution", 0) : 0},
      {"method", settings.value("method", "")},
      {"preset", settings.value("preset", "")},
      {"model", settings.at("model")},
      {"convention", tone.to_json()},
      {"psnr", {{"train", split_json(split_fit[0], split_truth[0], split_images[0])},
                {"heldout", split_json(split_fit[1], split_truth[1], split_images[1])}}},
      {"truth_ceiling_rendered", o.truth_ceiling},
      {"pixels", {{"object", object_pixels}, {"scored", scored_pixels},
                  {"scored_fraction", num(object_pixels ? double(scored_pixels) / double(object_pixels) : NAN)}}},
      {"per_view", per_view_json},
      {"comparisons", comparisons},
      {"truth",
       {{"texels_scored", brdf_rms.size()},
        {"texels", sf.texels.size()},
        {"brdf_rmse", d_rms.to_json()},
        {"brdf_relative_rmse", d_rel.to_json()},
        {"brdf_directions", fit::brdf_error_directions().size()},
        {"brdf_relative_rmse_observed", d_obs.to_json()},
        {"brdf_relative_rmse_observed_note", "at each texel's own sample directions, against the true BRDF there"},
        {"rho_d_abs_error", Distribution::of(rho_err).to_json()},
        {"lobes", lobes_comparable ? lobes_json : json("not compared: the fit has another lobe count than the truth")},
        {"normal_error_deg", d_norm.to_json()},
        {"normal_error_applies", normals_apply}}},
      {"speed",
       {{"fit_wall_s", fit.wall_seconds()},
        {"texels_fitted", brdf_rms.size()},
        {"evaluations_per_texel", d_evals.to_json()},
        {"seconds_per_texel", d_sec.to_json()},
        {"seconds_per_texel_note", "per-texel wall time inside one worker thread"}}},
      {"summary",
       {{"psnr_train_db", num(split_fit[0].psnr_db())},
        {"psnr_heldout_db", num(split_fit[1].psnr_db())},
        {"psnr_train_truth_at_texels_db", num(split_truth[0].psnr_db())},
        {"psnr_heldout_truth_at_texels_db", num(split_truth[1].psnr_db())},
        {"brdf_rmse", num(d_rms.median)},
        {"brdf_relative_rmse", num(d_rel.median)},
        {"brdf_relative_rmse_p90", num(d_rel.p90)},
        {"brdf_relative_rmse_observed", num(d_obs.median)},
        {"normal_error_deg", normals_apply ? num(d_norm.median) : json(nullptr)},
        {"fit_wall_s", fit.wall_seconds()},
        {"evals_per_texel", num(d_evals.mean)},
        {"seconds_per_texel", num(d_sec.median)},
        {"summary_note", "brdf_* and normal_error_deg are medians over fitted texels; evals_per_texel is the mean"}}},
      {"timings_s", {{"load", seconds_load}, {"truth_errors", seconds_truth}, {"render", render_s}, {"score", score_s},
                     {"total", seconds_since(t_start)}}}};
  write_file_atomic((fs::path(o.out_dir) / "eval.json").string(), out.dump(2) + "\n");
  return out;
}

}  // namespace cider::eval
