#include "cider/eval/pipeline.h"

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "cider/calibrate.h"
#include "cider/capture.h"
#include "cider/error.h"
#include "cider/eval/evaluate.h"
#include "cider/eval/report.h"
#include "cider/resample.h"
#include "cider/rig.h"
#include "cider/rng.h"

namespace cider::eval {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

std::string hex16(uint64_t h) {
  char b[17];
  std::snprintf(b, sizeof b, "%016llx", (unsigned long long)h);
  return b;
}

std::string read_bytes(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  if (!f) throw Error(p.string(), "cannot read");
  std::ostringstream s;
  s << f.rdbuf();
  return s.str();
}

// The scene's identity: the glTF file and every external buffer or image it names.
uint64_t scene_hash(const std::string& path) {
  std::string text = read_bytes(path);
  uint64_t h = hash_bytes(text, 0x5ce9e);
  json j = json::parse(text, nullptr, false);
  if (j.is_discarded()) return h;  // the renderer reports the parse error
  for (const char* key : {"buffers", "images"})
    if (j.contains(key))
      for (const json& b : j[key]) {
        std::string uri = b.value("uri", "");
        if (uri.empty() || uri.rfind("data:", 0) == 0) continue;
        fs::path p = fs::path(path).parent_path() / uri;
        if (fs::exists(p)) h = hash_bytes(read_bytes(p), h);
      }
  return h;
}

class StateFile {
 public:
  explicit StateFile(fs::path p) : path_(std::move(p)) {
    std::ifstream f(path_);
    if (f) state_ = json::parse(f, nullptr, false);
    if (!state_.is_object()) state_ = {{"format", "cider-pipeline"}, {"stages", json::object()}};
  }
  bool done(const std::string& stage, const std::string& hash) const {
    const json& s = state_["stages"];
    return s.contains(stage) && s[stage].value("hash", "") == hash && s[stage].value("status", "") == "done";
  }
  void record(const std::string& stage, const std::string& hash, double seconds, const json& extra = json::object()) {
    json e = {{"hash", hash}, {"status", "done"}, {"seconds", seconds}};
    e.update(extra);
    state_["stages"][stage] = e;
    std::ofstream f(path_.string() + ".partial");
    f << state_.dump(2) << "\n";
    f.close();
    fs::rename(path_.string() + ".partial", path_);
  }
  double seconds(const std::string& stage) const {
    const json& s = state_["stages"];
    return s.contains(stage) ? s[stage].value("seconds", 0.0) : 0.0;
  }

 private:
  fs::path path_;
  json state_;
};

}  // namespace

MethodSpec MethodSpec::parse(const std::string& text) {
  MethodSpec m;
  m.name = text;
  std::string s = text;
  const std::string plus = "+normals";
  if (s.size() > plus.size() && s.compare(s.size() - plus.size(), plus.size(), plus) == 0) {
    m.normals = true;
    s.resize(s.size() - plus.size());
  }
  size_t colon = s.find(':');
  std::string method = s.substr(0, colon);
  if (colon != std::string::npos) m.preset = s.substr(colon + 1);
  try {
    m.method = fit::parse_method(method);
  } catch (const Error&) {
    throw Error("--methods", "\"" + text + "\": expected method[:preset][+normals] with method lm, jde or cider");
  }
  if (!m.preset.empty()) {
    bool known = false;
    for (const auto& p : fit::preset_names()) known = known || p == m.preset;
    if (!known) throw Error("--methods", "\"" + text + "\": unknown preset \"" + m.preset + "\"");
  }
  return m;
}

std::string MethodSpec::folder() const {
  std::string f = name;
  for (char& c : f)
    if (c == ':') c = '-';
  return f;
}

fit::FitSettings method_settings(const MethodSpec& m, const PipelineOptions& o) {
  fit::FitSettings s = fit::preset(m.preset.empty() ? o.default_preset : m.preset, m.method);
  s.model.normals = m.normals;
  // LM stalls on the clamp (its Jacobian columns go flat there): the bound is for DE only.
  s.model.peak_bound = o.peak_bound && m.method != fit::Method::LM;
  if (o.min_samples > 0) s.min_samples = o.min_samples;
  if (o.max_generations > 0) s.jde.max_generations = o.max_generations;
  if (o.tile_texels > 0) s.tile_texels = o.tile_texels;
  s.seed = o.fit_seed;
  return s;
}

PipelineResult run_pipeline(const PipelineOptions& o) {
  if (o.out_dir.empty()) throw Error("run", "no output folder");
  if (o.methods.empty()) throw Error("--methods", "no methods given");
  if (o.cameras != "true" && o.cameras != "estimated") throw Error("--cameras", "expected true or estimated");
  fs::create_directories(o.out_dir);
  const fs::path out(o.out_dir);
  StateFile state(o.state_file.empty() ? out / "pipeline.json" : fs::path(o.state_file));
  PipelineResult res;
  auto log = [&](const StageRun& s) {
    res.stages.push_back(s);
    std::fprintf(stderr, "[run] %-22s %s%s\n", s.stage.c_str(), s.ran ? cider::fmt(s.seconds).c_str() : "up to date",
                 s.ran ? " s" : "");
  };

  // 1. render
  Rig rig = Rig::load(o.rig);
  if (o.spp > 0) rig.render.spp = o.spp;
  if (o.noise_gain > 0) {
    rig.sensor.enabled = true;
    rig.sensor.gain_e_per_unit = o.noise_gain;
    rig.sensor.seed = o.noise_seed;
  }
  const std::string capture = o.capture_dir.empty() ? (out / "capture").string() : o.capture_dir;
  // Stages are recorded under their output path, so a shared state file tells apart the
  // stages of different sweep points and knows when one output serves several.
  const std::string k_render = "render " + capture, k_cal = "calibrate " + capture;
  const std::string h_render = hex16(hash_bytes(rig.to_json().dump(), scene_hash(o.scene)));
  if (!state.done(k_render, h_render) || !fs::exists(fs::path(capture) / "manifest.json")) {
    auto t0 = std::chrono::steady_clock::now();
    CaptureOptions co;
    co.out_dir = capture;
    co.resume = true;
    co.force = true;  // a capture of other settings is replaced
    co.progress = o.progress;
    CaptureSummary s = render_capture(o.scene, rig, co);
    state.record(k_render, h_render, seconds_since(t0));
    log({"render", true, seconds_since(t0), std::to_string(s.images_written) + " images"});
  } else {
    log({"render", false, state.seconds(k_render), ""});
  }

  // 2. calibrate
  std::string h_cal = "true-cameras";
  if (o.cameras == "estimated") {
    h_cal = hex16(hash_bytes("calibrate:40", std::stoull(h_render, nullptr, 16)));
    if (!state.done(k_cal, h_cal) || !fs::exists(fs::path(capture) / "calibration" / "cameras_estimated.json")) {
      auto t0 = std::chrono::steady_clock::now();
      CalibrationReport r = calibrate_capture(capture, 40);
      double worst_rot = 0, worst_mm = 0;
      for (const auto& c : r.cameras) {
        if (!c.ok) throw Error(capture, "camera " + std::to_string(c.camera) + " could not be calibrated: " + c.problem);
        worst_rot = std::max(worst_rot, c.rotation_error_deg);
        worst_mm = std::max(worst_mm, c.translation_error_mm);
      }
      state.record(k_cal, h_cal, seconds_since(t0));
      log({"calibrate", true, seconds_since(t0),
           "worst camera " + cider::fmt(worst_rot) + " deg, " + cider::fmt(worst_mm) + " mm"});
    } else {
      log({"calibrate", false, state.seconds(k_cal), ""});
    }
  }

  // 3. resample
  ResampleOptions ro;
  ro.cameras = o.cameras;
  ro.texels.atlas_resolution = o.atlas;
  ro.normal_noise_deg = o.normal_noise_deg;
  ro.progress = o.progress;
  const std::string samples = o.samples_path.empty() ? (out / "samples.bin").string() : o.samples_path;
  const std::string k_res = "resample " + samples;
  json ro_json = {{"cameras", ro.cameras}, {"atlas", ro.texels.atlas_resolution}, {"patch", ro.texels.patch_texel_size},
                  {"min_cos", ro.min_cos}, {"saturation", ro.saturation}, {"normal_noise_deg", ro.normal_noise_deg},
                  {"seed", ro.seed}};
  const std::string h_res = hex16(hash_bytes(ro_json.dump() + h_cal, std::stoull(h_render, nullptr, 16)));
  if (!state.done(k_res, h_res) || !fs::exists(samples)) {
    auto t0 = std::chrono::steady_clock::now();
    if (fs::path(samples).has_parent_path()) fs::create_directories(fs::path(samples).parent_path());
    ResampleSummary s = resample_capture(capture, samples, ro);
    state.record(k_res, h_res, seconds_since(t0));
    log({"resample", true, seconds_since(t0), std::to_string(s.texels) + " texels, " + std::to_string(s.samples) + " samples"});
  } else {
    log({"resample", false, state.seconds(k_res), ""});
  }

  // 4. fit and 5. eval, per method
  std::vector<ReportEntry> entries;
  json eval_hashes = json::array();
  for (const MethodSpec& m : o.methods) {
    const fit::FitSettings fs_ = method_settings(m, o);
    const std::string fit_dir = (out / ("fit-" + m.folder())).string(), eval_dir = (out / ("eval-" + m.folder())).string();
    const std::string h_fit = hex16(hash_bytes(fs_.to_json().dump(), std::stoull(h_res, nullptr, 16)));
    const std::string st_fit = "fit " + m.name, st_eval = "eval " + m.name;
    const std::string k_fit = "fit " + fit_dir, k_eval = "eval " + eval_dir;
    if (!state.done(k_fit, h_fit) || !fs::exists(fs::path(fit_dir) / "texels.csv")) {
      auto t0 = std::chrono::steady_clock::now();
      fit::SurfaceFitOptions fo{.out_dir = fit_dir, .resume = true, .force = true, .progress = o.progress};
      auto s = fit::fit_samples_file(samples, fs_, fo);
      state.record(k_fit, h_fit, seconds_since(t0));
      log({st_fit, true, seconds_since(t0),
           std::to_string(s.fitted) + " texels fitted" +
               (s.tiles_done_before ? ", " + std::to_string(s.tiles_done_before) + " tiles resumed" : "")});
    } else {
      log({st_fit, false, state.seconds(k_fit), ""});
    }
    json eo_json = {{"white_level", o.white_level}, {"truth_ceiling", true}};
    const std::string h_eval = hex16(hash_bytes(eo_json.dump() + h_fit, std::stoull(h_render, nullptr, 16)));
    if (!state.done(k_eval, h_eval) || !fs::exists(fs::path(eval_dir) / "eval.json")) {
      auto t0 = std::chrono::steady_clock::now();
      EvalOptions eo;
      eo.out_dir = eval_dir;
      eo.samples = samples;
      eo.white_level = o.white_level;
      eo.progress = o.progress;
      evaluate_fit(capture, fit_dir, eo);
      state.record(k_eval, h_eval, seconds_since(t0));
      log({st_eval, true, seconds_since(t0), ""});
    } else {
      log({st_eval, false, state.seconds(k_eval), ""});
    }
    entries.push_back({m.name, "eval-" + m.folder(), "fit-" + m.folder()});
    eval_hashes.push_back(m.name + "=" + h_eval);
  }

  // 6. report
  const std::string h_rep = hex16(hash_bytes(eval_hashes.dump() + (o.plots ? "plots" : ""), 0x4e9));
  res.report_md_path = (out / "report.md").string();
  const std::string k_rep = "report " + o.out_dir;
  if (!state.done(k_rep, h_rep) || !fs::exists(out / "report.json") || !fs::exists(out / "report.md")) {
    auto t0 = std::chrono::steady_clock::now();
    json stages = json::array();
    for (const StageRun& s : res.stages)
      stages.push_back({{"stage", s.stage}, {"ran", s.ran}, {"seconds", s.seconds}, {"note", s.note}});
    res.report = write_report(o.out_dir, entries, stages, o.plots);
    state.record(k_rep, h_rep, seconds_since(t0));
    log({"report", true, seconds_since(t0), ""});
  } else {
    std::ifstream f(out / "report.json");
    res.report = json::parse(f, nullptr, false);
    log({"report", false, state.seconds(k_rep), ""});
  }
  return res;
}

}  // namespace cider::eval
