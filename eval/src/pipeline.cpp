#include "cider/eval/pipeline.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <functional>
#include <optional>

#include "cider/calibrate.h"
#include "cider/data_files.h"
#include "cider/hdr.h"
#include "cider/capture.h"
#include "cider/error.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/eval/budget.h"
#include "cider/eval/evaluate.h"
#include "cider/eval/refine.h"
#include "cider/eval/report.h"
#include "cider/resample.h"
#include "cider/rig.h"
#include "cider/rng.h"
#include "cider/scene.h"

namespace cider::eval {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

class StateFile {
 public:
  explicit StateFile(fs::path p) : path_(std::move(p)) {
    std::error_code ec;
    base_ = fs::weakly_canonical(fs::absolute(path_.parent_path().empty() ? fs::path(".") : path_.parent_path(), ec), ec);
    std::ifstream f(path_);
    if (f) state_ = json::parse(f, nullptr, false);
    if (f && !state_.is_object())  // every stage checks its own outputs again (resume), so nothing is lost
      std::fprintf(stderr, "%s: damaged (not JSON); every stage is checked again\n", path_.string().c_str());
    // A newer cider's state is refused (its stages' records may mean something else here); one
    // without a version is this format's first.
    if (state_.is_object() && state_.contains("format_version"))
      check_format(state_, path_.string(), "cider-pipeline", 1, 1);
    if (!state_.is_object() || !state_.contains("stages") || !state_["stages"].is_object())
      state_ = {{"format", "cider-pipeline"}, {"stages", json::object()}};
    state_["format_version"] = 1;
    state_["software"] = software_json();
  }
  // How the state names a path in its keys and records: relative to the state file's folder
  // when inside it, else absolute (normalised), so that a run started from another working
  // directory, or its folder moved to another mount point, is still recognised.
  std::string name(const fs::path& p) const {
    std::error_code ec;
    const fs::path a = fs::weakly_canonical(fs::absolute(p, ec), ec);
    const fs::path rel = a.lexically_relative(base_);
    if (!rel.empty() && *rel.begin() != "..") return rel.generic_string();
    return a.generic_string();
  }
  // Done with this input hash, and its outputs still the files the stage finished (size and
  // content: an output damaged or edited since is made again, and the run says so).
  bool done(const std::string& stage, const std::string& hash, const std::vector<fs::path>& outputs) const {
    const json& s = state_["stages"];
    if (!s.contains(stage) || s[stage].value("hash", "") != hash || s[stage].value("status", "") != "done") return false;
    for (const fs::path& output : outputs) {
      if (!fs::exists(output)) return false;
      const json& recorded = s[stage].value("outputs", json::object());
      const std::string key = name(output);
      if (!recorded.contains(key)) continue;  // a folder, or recorded by an older cider
      const std::string problem = file_problem(output.string(), FileRecord::from_json(recorded[key], path_.string()));
      if (!problem.empty()) {
        std::fprintf(stderr, "[run] %s: %s since the stage finished; it runs again\n", output.string().c_str(), problem.c_str());
        return false;
      }
    }
    return true;
  }
  void record(const std::string& stage, const std::string& hash, double seconds, const std::vector<fs::path>& outputs) {
    json entry = {{"hash", hash}, {"status", "done"}, {"seconds", seconds}, {"outputs", json::object()}};
    for (const fs::path& output : outputs)
      if (fs::is_regular_file(output)) entry["outputs"][name(output)] = record_of(read_file(output.string())).to_json();
    state_["stages"][stage] = entry;
    write_file_atomic(path_.string(), state_.dump(2) + "\n");
  }
  // What a stage made: its input hash with the records of the outputs it finished, so that a
  // stage downstream runs again when an output was made again, even from the same inputs.
  uint64_t made(const std::string& stage, uint64_t hash) const {
    const json& s = state_["stages"];
    return hash_bytes(s.contains(stage) ? s[stage].value("outputs", json::object()).dump() : std::string(), hash);
  }
  double seconds(const std::string& stage) const {
    const json& s = state_["stages"];
    return s.contains(stage) ? s[stage].value("seconds", 0.0) : 0.0;
  }

 private:
  fs::path path_;
  fs::path base_;  // the state file's folder, absolute: what name() is relative to
  json state_;
};

}  // namespace

MethodSpec MethodSpec::parse(const std::string& text) {
  const fit::MethodChoice c = fit::parse_method_choice(text, "--methods");
  MethodSpec m;
  m.name = text;
  m.method = c.method;
  m.preset = c.preset;
  m.normals = c.normals;
  m.select = c.select;
  m.share = c.share;
  m.refine = c.refine;
  m.family = c.family;
  return m;
}

MethodSpec MethodSpec::base() const {
  if (!refine) return *this;
  std::string text = name;
  text.erase(text.find("+refine"), 7);
  return parse(text);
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
  s.select_model = m.select;
  s.share_lobes = m.share;
  s.refine.enabled = m.refine;
  if (m.family != Family::Lafortune) {
    s.model.family = m.family;
    s.model.lobes = 1;  // the microfacet family's one specular lobe
  }
  // LM stalls on the clamp (its Jacobian columns go flat there): the bound is for DE only.
  s.model.peak_bound = o.peak_bound && fit::method_info(m.method).peak_bound;
  if (o.min_samples) s.min_samples = *o.min_samples;
  if (o.de_objective) s.de_objective = *o.de_objective;
  if (o.max_generations) s.jde.max_generations = *o.max_generations;
  if (o.tile_texels) s.tile_texels = *o.tile_texels;
  s.seed = o.fit_seed;
  return s;
}

Rig pipeline_rig(const PipelineOptions& o) {
  const std::string path = rig_or_default(o.rig);
  Rig rig = Rig::load(path);
  if (!o.rig_patch.is_null()) rig = rig.with(o.rig_patch, path + ": rig variant \"" + o.rig_variant + "\"");
  if (o.spp) rig = rig.with({{"render", {{"spp", *o.spp}}}}, "--spp " + std::to_string(*o.spp));
  if (!(o.noise_gain >= 0 && std::isfinite(o.noise_gain)))
    throw Error("--noise-gain", "noise gain = " + fmt(o.noise_gain) + ": must be a finite number >= 0 (0 = off)");
  if (o.noise_gain > 0) {
    rig.sensor.enabled = true;
    rig.sensor.gain_e_per_unit = o.noise_gain;
    rig.sensor.seed = o.noise_seed;
  }
  if (o.ldr_bits != 0) {
    if (o.ldr_bits != 8 && o.ldr_bits != 12) throw Error("--ldr", "expected 8 or 12 bits, got " + std::to_string(o.ldr_bits));
    rig.ldr.enabled = true;
    rig.ldr.bits = o.ldr_bits;
  }
  return rig;
}

ResampleOptions pipeline_resample_options(const PipelineOptions& o) {
  ResampleOptions ro;
  ro.cameras = o.cameras;
  ro.texels.atlas_resolution = o.atlas;
  ro.texels.patch_texel_size = o.patch_texel_m;
  ro.normal_noise_deg = o.normal_noise_deg;
  ro.camera_error_deg = o.camera_error_deg;
  ro.camera_error_mm = o.camera_error_mm;
  ro.max_samples = o.max_samples;
  ro.progress = o.progress;
  return ro;
}

namespace {
// The pipeline's phases in order: what `until` names and a shard runs.
enum class Phase { Render, Resample, Fit, Eval, Report };
constexpr const char* kPhaseNames[] = {"render", "resample", "fit", "eval", "report"};

Phase parse_phase(const std::string& text, const std::string& source) {
  for (int i = 0; i < 5; ++i)
    if (text == kPhaseNames[i]) return Phase(i);
  throw Error(source, "until = \"" + text + "\": must be render, resample, fit, eval or report");
}
}  // namespace

void PipelineOptions::validate(const std::string& source) const {
  if (methods.empty()) throw Error(source, "no methods to fit (--methods)");
  const Phase last = parse_phase(until, source);
  if (!shard.whole() && last != Phase::Render && last != Phase::Fit && last != Phase::Eval)
    throw Error(source, "a shard (--shard " + shard.to_string() + ") runs stage render, fit or eval (--until), not " + until);
  if (!(white_level > 0 && std::isfinite(white_level)))
    throw Error(source, "white_level (--white-level) = " + fmt(white_level) + ": must be a finite number > 0");
  parse_texel_filter(texel_filter, source + ": texel_filter");
  pipeline_rig(*this);
  pipeline_resample_options(*this).validate(source);
  for (const MethodSpec& m : methods) method_settings(m, *this).validate(source + ": method " + m.name);
}

namespace {
// The options of `ro` with the true cameras and no camera error: the true_cameras rung's
// resampling (everything else, normal noise included, stays).
ResampleOptions with_true_cameras(const ResampleOptions& ro) {
  ResampleOptions rt = ro;
  rt.cameras = "true";
  rt.camera_error_deg = rt.camera_error_mm = 0;
  return rt;
}
}  // namespace

BudgetFits prepare_budget(const std::string& capture_dir, const std::string& samples_path, const std::string& fit_dir,
                          const std::string& budget_dir, bool progress) {
  const fit::SamplesFile sf = fit::read_samples(samples_path);
  if (!sf.header.contains("resample_options"))
    throw Error(samples_path, "names no resample_options (not written by cider resample, or by an older one): "
                              "resample again to evaluate its budget");
  const ResampleOptions ro = ResampleOptions::from_json(sf.header["resample_options"], samples_path);
  const fit::SurfaceFit f = fit::read_surface_fit(fit_dir);
  const fit::FitSettings settings =
      fit::FitSettings::from_json(f.info.at("settings"), (fs::path(fit_dir) / "fit.json").string());
  fs::create_directories(budget_dir);
  const fs::path bdir(budget_dir);
  BudgetFits b;
  std::string samples_true = samples_path;
  ResampleOptions rt = with_true_cameras(ro);
  rt.progress = progress;
  if (rt.to_json() != ro.to_json()) {
    samples_true = (bdir / "samples-true-cameras.bin").string();
    bool reuse = false;
    if (fs::exists(samples_true)) {
      const fit::SamplesFile old = fit::read_samples(samples_true);
      reuse = old.version == fit::kSamplesFormatVersion && old.header.value("resample_options", json()) == rt.to_json() &&
              old.header.contains("normal_jump_radius_m") &&
              old.header.value("capture_config_hash", "") == sf.header.value("capture_config_hash", "");
    }
    if (!reuse) resample_capture(capture_dir, samples_true, rt);
    b.true_cameras_samples = samples_true;
    b.true_cameras_fit = (bdir / "fit-true-cameras").string();
  }
  b.perfect_samples = (bdir / "samples-perfect.bin").string();
  write_perfect_samples(capture_dir, samples_true, b.perfect_samples);
  b.perfect_fit = (bdir / "fit-perfect-samples").string();
  auto fit_into = [&](const std::string& from, const std::string& dir) {
    fit::SurfaceFitOptions fo{.out_dir = dir, .resume = true, .force = true, .progress = progress};
    fit::fit_samples_file(from, settings, fo);
  };
  if (!b.true_cameras_fit.empty()) fit_into(b.true_cameras_samples, b.true_cameras_fit);
  fit_into(b.perfect_samples, b.perfect_fit);
  return b;
}

namespace {

// One fit of one method and what evaluates it.
struct MethodRun {
  const MethodSpec* method;
  std::string fit_dir, eval_dir, eval_key;
  uint64_t h_eval;
  std::optional<BudgetFits> budget;
};

// One run of the pipeline: its options, the state file, and what each stage hands the next
// (paths and input hashes). Each stage runs unless the state file records it done with the
// same input hash and its outputs as it finished them.
struct PipelineRun {
  const PipelineOptions& o;
  const fs::path out;
  StateFile state;
  PipelineResult res;
  const Rig rig;
  const ResampleOptions ro;
  std::string capture, samples, samples_true, samples_perfect;
  uint64_t h_render = 0, h_sensor = 0, h_cal = 0, h_res = 0, h_res_true = 0, h_perfect = 0;
  bool budget_true_cameras = false, budget_possible = false;
  std::vector<MethodRun> runs;
  std::vector<ReportEntry> entries;

  const Phase until;
  Phase phase = Phase::Render;  // of the stages running now

  explicit PipelineRun(const PipelineOptions& opt)
      : o(opt), out(opt.out_dir),
        state(opt.state_file.empty() ? fs::path(opt.out_dir) / "pipeline.json" : fs::path(opt.state_file)),
        rig(pipeline_rig(opt)), ro(pipeline_resample_options(opt)), until(parse_phase(opt.until, "--until")) {}

  bool sharded() const { return !o.shard.whole(); }
  // A shard's stages before its own must be finished: it never runs them (its siblings would too).
  void require_finished(const std::string& name, const std::string& key, uint64_t hash, const std::vector<fs::path>& outputs) {
    if (sharded() && phase != until && !up_to_date(key, hash, outputs))
      throw Error(o.out_dir, "stage \"" + name + "\" is not finished: the shards of stage " + o.until +
                                 " start after a run with --until " + kPhaseNames[int(until) - 1] +
                                 " (docs/pipeline.md)");
  }

  // Whether the state file records `key` (the stage and its output path, so a shared state
  // file tells the stages of different sweep points apart and knows when one output serves
  // several) done with this input hash and the outputs are there as it finished them.
  bool up_to_date(const std::string& key, uint64_t hash, const std::vector<fs::path>& outputs) {
    return state.done(key, hex16(hash), outputs);
  }
  void log(const StageRun& run) {
    std::fprintf(stderr, "[run] %-22s %s%s\n", run.stage.c_str(), run.ran ? cider::fmt(run.seconds).c_str() : "up to date",
                 run.ran ? " s" : "");
    res.stages.push_back(run);
  }
  // Runs `work` unless up to date; `work` returns a note for the report. Returns what the stage
  // made (StateFile::made), the hash its downstream stages build on.
  // `damaged`, when given, says what is wrong with outputs the state file does not record one
  // by one (a capture's images: the manifest records them); "" when nothing is.
  uint64_t stage(const std::string& name, const std::string& key, uint64_t hash, const std::vector<fs::path>& outputs,
                 const std::function<std::string()>& work, const std::function<std::string()>& damaged = {}) {
    StageRun run{name, false, state.seconds(key), ""};
    require_finished(name, key, hash, outputs);
    bool current = up_to_date(key, hash, outputs);
    if (current && damaged)
      if (const std::string problem = damaged(); !problem.empty()) {
        std::fprintf(stderr, "[run] %s since the stage finished; it runs again\n", problem.c_str());
        current = false;
      }
    if (!current) {
      const auto t0 = std::chrono::steady_clock::now();
      run.note = work();
      run.ran = true;
      run.seconds = seconds_since(t0);
      if (sharded()) {  // its part only: the merge records the stage
        run.stage += " (shard " + o.shard.to_string() + ")";
        log(run);
        return hash;
      }
      state.record(key, hex16(hash), run.seconds, outputs);
    }
    log(run);
    return state.made(key, hash);
  }

  void render_stage();
  void calibrate_stages();
  void resample_stage();
  void budget_sample_stages();
  // `tiles_from`: an earlier fit of the same samples whose settings differ only in sharing.
  uint64_t fit_stage(const std::string& name, const std::string& fit_dir, const std::string& from,
                     const fit::FitSettings& settings, uint64_t h_samples, const std::string& tiles_from = "");
  // +refine: the refinement of the finished fit base_dir (of `from`) into fit_dir.
  uint64_t refine_stage(const std::string& name, const std::string& fit_dir, const std::string& base_dir,
                        const std::string& from, const fit::FitSettings& settings, uint64_t h_base);
  void fit_stages();
  void eval_stage();
  void report_stage();
};

namespace {
// capture_problem, once per capture and process while its manifest is unchanged: a sweep's
// points share captures and run in one process, and each would read the whole capture again.
std::string capture_problem_once(const std::string& capture) {
  static std::mutex mutex;
  static std::map<std::string, FileRecord> verified;  // capture folder -> its manifest when it passed
  std::error_code ec;
  const std::string key = fs::weakly_canonical(fs::absolute(capture, ec), ec).string();
  const fs::path manifest = fs::path(capture) / "manifest.json";
  if (!fs::exists(manifest)) return capture_problem(capture);
  const FileRecord now = record_of(read_file(manifest.string()));
  {
    std::lock_guard<std::mutex> g(mutex);
    if (auto it = verified.find(key); it != verified.end() && it->second == now) return "";
  }
  const std::string problem = capture_problem(capture);
  std::lock_guard<std::mutex> g(mutex);
  if (problem.empty()) verified[key] = now;
  return problem;
}
}  // namespace

void PipelineRun::render_stage() {
  // 1. render
  capture = o.capture_dir.empty() ? (out / "capture").string() : o.capture_dir;
  h_render = stage("render", "render " + state.name(capture), hash_bytes(capture_config_hash(o.scene, rig)),
                   {fs::path(capture) / "manifest.json"}, [&] {
    CaptureOptions co;
    co.out_dir = capture;
    co.resume = true;
    co.force = true;  // a capture of other settings is replaced
    co.progress = o.progress;
    co.shard = o.shard;
    if (sharded()) co.force = false;  // a shard never deletes (its siblings' views)
    return std::to_string(render_capture(o.scene, rig, co).images_written) + " images";
  }, [&] { return sharded() ? std::string() : capture_problem_once(capture); });
  res.captures = size_t(rig.capture_count());
  res.render_seconds = state.seconds("render " + state.name(capture));
}

void PipelineRun::calibrate_stages() {
  // 2. the LDR sensor's calibration: response, colour gains, merged HDR images (of the
  //    object captures and of the calibration session, which the poses then come from)
  if (rig.ldr.enabled) {
    h_sensor = stage("calibrate sensor", "calibrate sensor " + state.name(capture), hash_bytes("calibrate sensor", h_render),
          {fs::path(capture) / "calibration" / "sensor_calibration.json"}, [&] {
            SensorCalibration s = calibrate_sensor(capture, o.progress);
            double resp = 0, gain = 0, rad = -1;
            for (const auto& c : s.cameras) {
              resp = std::max(resp, c.response_median_error);
              gain = std::max(gain, c.gain_ratio_error);
              if (std::isfinite(c.radiance_median_error)) rad = std::max(rad, c.radiance_median_error);
            }
            return std::to_string(s.merged) + " HDR images; worst camera: response " + cider::fmt(resp) +
                   ", gain ratio " + cider::fmt(gain) + ", radiance " +
                   (rad >= 0 ? cider::fmt(rad) : std::string("not measured (images merged earlier)")) +
                   " (median rel. errors)";
          });
  }

  // 2b. calibrate the cameras' poses
  constexpr int kMinCorners = 40;
  h_cal = hash_bytes("true cameras");
  if (o.cameras == "estimated") {
    h_cal = stage("calibrate", "calibrate " + state.name(capture),
                  hash_bytes("calibrate " + std::to_string(kMinCorners), rig.ldr.enabled ? h_sensor : h_render),
                  {fs::path(capture) / "calibration" / "cameras_estimated.json"}, [&] {
      CalibrationReport r = calibrate_capture(capture, kMinCorners);
      double worst_rot = 0, worst_mm = 0, worst_centre = 0;
      for (const auto& c : r.cameras) {
        if (!c.ok) throw Error(capture, "camera " + std::to_string(c.camera) + " could not be calibrated: " + c.problem);
        worst_rot = std::max(worst_rot, c.rotation_error_deg);
        worst_mm = std::max(worst_mm, c.translation_error_mm);
        worst_centre = std::max(worst_centre, c.center_error_mm);
      }
      return "worst camera " + cider::fmt(worst_rot) + " deg, translation " + cider::fmt(worst_mm) + " mm, centre " +
             cider::fmt(worst_centre) + " mm";
    });
  }
  if (rig.ldr.enabled) h_cal = hash_bytes("sensor calibrated", h_cal);
}

namespace {
// What a resampling's samples file depends on besides its inputs: the options and the file
// format (a file another format wrote is made again), and what its header records (the
// creases near each texel, normal_jump_deg).
std::string samples_format(const ResampleOptions& ro) {
  return ro.to_json().dump() + " samples format " + std::to_string(fit::kSamplesFormatVersion) + ", creases";
}
}  // namespace

void PipelineRun::resample_stage() {
  // 3. resample
  samples = o.samples_path.empty() ? (out / "samples.bin").string() : o.samples_path;
  h_res = stage("resample", "resample " + state.name(samples), hash_bytes(samples_format(ro), h_render ^ h_cal), {samples}, [&] {
    if (fs::path(samples).has_parent_path()) fs::create_directories(fs::path(samples).parent_path());
    ResampleSummary s = resample_capture(capture, samples, ro);
    return std::to_string(s.texels) + " texels (" + s.texel_layout + "), " + std::to_string(s.samples) + " samples";
  });
}

void PipelineRun::budget_sample_stages() {
  // 3b. the error budget's samples: resampled with the true cameras (unless the pipeline's
  //     already were), and their perfect counterpart (exact values at the texel centres)
  samples_true = samples;
  h_res_true = h_res;
  // A material outside the model family (subsurface plastic) has no exact samples and no
  // true Lafortune BRDF: the budget is reported as not available instead.
  budget_possible = o.budget;
  if (o.budget) {
    auto scene = Scene::load_gltf(o.scene);
    for (const MaterialField& m : scene->materials()) budget_possible = budget_possible && !m.plastic;
    if (!budget_possible)
      std::fprintf(stderr, "[run] budget: not available, %s has a subsurface plastic (outside the model family)\n",
                   o.scene.c_str());
  }
  if (budget_possible) {
    const fs::path sp(samples);
    auto beside = [&](const std::string& tag) {
      return (sp.parent_path() / (sp.stem().string() + "-" + tag + sp.extension().string())).string();
    };
    const ResampleOptions rt = with_true_cameras(ro);
    budget_true_cameras = rt.to_json() != ro.to_json();
    if (budget_true_cameras) {
      samples_true = beside("true-cameras");
      const uint64_t h_cal_true =
          rig.ldr.enabled ? hash_bytes("sensor calibrated", hash_bytes("true cameras", h_sensor)) : hash_bytes("true cameras");
      h_res_true = stage("resample (true cameras)", "resample " + state.name(samples_true),
                         hash_bytes(samples_format(rt), h_render ^ h_cal_true), {samples_true}, [&] {
        ResampleSummary s = resample_capture(capture, samples_true, rt);
        return std::to_string(s.samples) + " samples";
      });
    }
    samples_perfect = beside("perfect");
    h_perfect = stage("perfect samples", "perfect samples " + state.name(samples_perfect), hash_bytes("perfect samples", h_res_true),
                      {samples_perfect}, [&] {
      write_perfect_samples(capture, samples_true, samples_perfect);
      return std::string("exact values at the texel centres, directions of ") + fs::path(samples_true).filename().string();
    });
  }
}

uint64_t PipelineRun::fit_stage(const std::string& name, const std::string& fit_dir, const std::string& from,
                                const fit::FitSettings& settings, uint64_t h_samples, const std::string& tiles_from) {
  // The fit folder's format is part of its input: a folder another format wrote is fitted again.
  const uint64_t h_fit =
      hash_bytes(settings.to_json().dump() + " fit format " + std::to_string(fit::kFitFormatVersion), h_samples);
  return stage(name, "fit " + state.name(fit_dir), h_fit, {fs::path(fit_dir) / "texels.csv"}, [&] {
    fit::SurfaceFitOptions fo{
        .out_dir = fit_dir, .resume = true, .force = true, .progress = o.progress, .tiles_from = tiles_from};
    if (sharded()) {
      // Shared lobes start from a finished per-texel fit: the merge fits them.
      if (!tiles_from.empty()) return std::string("left to the merge (it starts from a finished fit)");
      fo.force = false;  // a shard never deletes (its siblings' tiles)
      fo.shard = o.shard;
    }
    auto s = fit::fit_samples_file(from, settings, fo);
    if (!tiles_from.empty() && s.fitted == 0)
      return "per-texel fits from " + fs::path(tiles_from).filename().string() + ", then the sharing pass";
    return std::to_string(s.fitted) + " texels fitted" +
           (s.tiles_done_before ? ", " + std::to_string(s.tiles_done_before) + " tiles resumed or copied" : "");
  });
}

uint64_t PipelineRun::refine_stage(const std::string& name, const std::string& fit_dir, const std::string& base_dir,
                                  const std::string& from, const fit::FitSettings& settings, uint64_t h_base) {
  // The refinement reads the capture's geometry and lamps and the samples' cameras.
  const uint64_t h =
      hash_bytes(settings.to_json().dump() + " refine of " + state.name(base_dir) + ", fit format " + std::to_string(fit::kFitFormatVersion),
                 h_base ^ h_render ^ h_cal);
  return stage(name, "fit " + state.name(fit_dir), h, {fs::path(fit_dir) / "texels.csv"}, [&] {
    if (sharded()) return std::string("left to the merge (it starts from a finished fit)");
    const RefineSummary r = refine_fit(capture, from, base_dir, fit_dir, settings, {.force = true, .progress = o.progress, .start_from = {}});
    return "objective " + cider::fmt(r.objective.front()) + " -> " + cider::fmt(r.objective.back()) + " (" + r.stopped + ")";
  });
}

void PipelineRun::fit_stages() {
  // 4. fit, per method (and per budget rung). A method with shared lobes starts from the
  // per-texel fits of an earlier method that differs from it only in sharing.
  std::vector<std::pair<fit::FitSettings, size_t>> unshared;  // (settings, index in runs) of methods without sharing
  for (const MethodSpec& m : o.methods) {
    const fit::FitSettings settings = method_settings(m, o);
    const std::string fit_dir = (out / ("fit-" + m.folder())).string(), eval_dir = (out / ("eval-" + m.folder())).string();
    // A refined method's per-texel fit is its base method's (the same folder when both are listed).
    const MethodSpec base_method = m.base();
    const fit::FitSettings base_settings = fit::without_refine(settings);
    const std::string base_dir = (out / ("fit-" + base_method.folder())).string();
    std::optional<MethodRun> base;  // a copy: runs grows below
    if (base_settings.share_lobes)
      for (const auto& [other, i] : unshared)
        if (fit::differ_only_in_sharing(other, base_settings)) base = runs[i];
    uint64_t h_fit = fit_stage("fit " + base_method.name, base_dir, samples, base_settings, h_res, base ? base->fit_dir : "");
    if (m.refine) h_fit = refine_stage("refine " + m.name, fit_dir, base_dir, samples, settings, h_fit);
    runs.push_back({&m, fit_dir, eval_dir, "eval " + state.name(eval_dir), 0, std::nullopt});
    uint64_t h_budget = 0;
    if (o.budget && !budget_possible) runs.back().budget = BudgetFits{};  // eval.json says why there is none
    if (budget_possible) {
      BudgetFits b;
      const fs::path bdir = out / "budget";
      if (budget_true_cameras) {
        const std::string base_tc = (bdir / ("fit-" + base_method.folder() + "-true-cameras")).string();
        b.true_cameras_fit = (bdir / ("fit-" + m.folder() + "-true-cameras")).string();
        b.true_cameras_samples = samples_true;
        h_budget = fit_stage("fit " + base_method.name + " (true cameras)", base_tc, samples_true, base_settings, h_res_true,
                             base && base->budget ? base->budget->true_cameras_fit : "");
        if (m.refine)
          h_budget = refine_stage("refine " + m.name + " (true cameras)", b.true_cameras_fit, base_tc, samples_true,
                                  settings, h_budget);
      }
      // Perfect samples are point values at the texel centres, not reads of pixels: a refined
      // method's perfect-samples rung is its base's fit to them (what refinement aims at).
      b.perfect_fit = (bdir / ("fit-" + base_method.folder() + "-perfect-samples")).string();
      b.perfect_samples = samples_perfect;
      h_budget = hash_bytes("budget", h_budget ^ fit_stage("fit " + base_method.name + " (perfect samples)", b.perfect_fit,
                                                           samples_perfect, base_settings, h_perfect,
                                                           base && base->budget ? base->budget->perfect_fit : ""));
      runs.back().budget = b;
    }
    if (!settings.share_lobes && !m.refine) unshared.push_back({settings, runs.size() - 1});
    runs.back().h_eval = hash_bytes(
        json{{"white_level", o.white_level}, {"truth_ceiling", true}, {"texel_filter", o.texel_filter},
             {"budget", o.budget}}.dump(),
        h_fit ^ h_render ^ h_budget);
  }
}

// Every method not up to date in one pass over the capture (each image read once, the truth
// maps rendered once per set of fitted texels); each is recorded on its own.
void PipelineRun::eval_stage() {
  std::vector<FitToEvaluate> to_eval;
  std::vector<const MethodRun*> pending;
  for (const MethodRun& r : runs)
    if (!up_to_date(r.eval_key, r.h_eval, {fs::path(r.eval_dir) / "eval.json"})) {
      pending.push_back(&r);
      to_eval.push_back({r.fit_dir, r.eval_dir, r.budget});
    }
  double seconds = 0;
  if (!pending.empty()) {
    EvalOptions eo;
    eo.samples = samples;
    eo.white_level = o.white_level;
    eo.texel_filter = parse_texel_filter(o.texel_filter, "--texel-filter");
    eo.progress = o.progress;
    eo.shard = o.shard;  // a shard: its views only; the merge records the stage
    const auto t0 = std::chrono::steady_clock::now();
    evaluate_fits(capture, to_eval, eo);
    seconds = seconds_since(t0);
    if (sharded()) {
      log({"eval (shard " + o.shard.to_string() + ")", true, seconds, std::to_string(pending.size()) + " methods"});
      return;
    }
    for (const MethodRun* r : pending)
      state.record(r->eval_key, hex16(r->h_eval), seconds, {fs::path(r->eval_dir) / "eval.json"});
  }
  const std::string note = pending.size() > 1 ? "one pass for " + std::to_string(pending.size()) + " methods" : "";
  for (const MethodRun& r : runs) {
    const bool ran = std::find(pending.begin(), pending.end(), &r) != pending.end();
    log({"eval " + r.method->name, ran, ran ? seconds : state.seconds(r.eval_key), ran ? note : ""});
  }
}

void PipelineRun::report_stage() {
  uint64_t h_evals = 0;
  for (const MethodRun& r : runs) {
    entries.push_back({r.method->name, "eval-" + r.method->folder(), "fit-" + r.method->folder()});
    h_evals = hash_bytes(r.method->name, h_evals ^ state.made(r.eval_key, r.h_eval));
  }

  // 6. report
  res.report_md_path = (out / "report.md").string();
  const uint64_t h_rep = hash_bytes(o.plots ? "plots" : "no plots", h_evals);
  bool wrote = false;
  stage("report", "report " + state.name(o.out_dir), h_rep, {out / "report.json", out / "report.md"}, [&] {
    json stages = json::array();
    for (const StageRun& s : res.stages)
      stages.push_back({{"stage", s.stage}, {"ran", s.ran}, {"seconds", s.seconds}, {"note", s.note}});
    // The stages' warnings: the render's preflight, the resampling's and each fit's.
    json warnings = json::array();
    for (const json& w : load_manifest(capture).value("warnings", json::array())) warnings.push_back("render: " + w.get<std::string>());
    for (const json& w : fit::read_samples_header(samples).value("warnings", json::array()))
      warnings.push_back("resample: " + w.get<std::string>());
    for (const ReportEntry& e : entries)
      for (const json& w : json::parse(read_file((out / e.fit_dir / "fit.json").string())).value("warnings", json::array()))
        warnings.push_back("fit " + e.name + ": " + w.get<std::string>());
    res.report = write_report(o.out_dir, entries, stages, o.plots, warnings);
    wrote = true;
    return std::string();
  });
  if (!wrote) res.report = json::parse(read_file((out / "report.json").string()));
}

}  // namespace

PipelineResult run_pipeline(const PipelineOptions& o) {
  if (o.out_dir.empty()) throw Error("run", "no output folder");
  o.validate("run options");  // refused before any work
  const FolderLock lock(o.out_dir, !o.shard.whole(), "cider run");
  PipelineRun run(o);
  run.render_stage();      // 1.
  if (run.until == Phase::Render) return std::move(run.res);
  run.phase = Phase::Resample;
  run.calibrate_stages();  // 2. the LDR sensor's response and HDR merge; the cameras' poses
  run.resample_stage();    // 3.
  run.budget_sample_stages();
  if (run.until == Phase::Resample) return std::move(run.res);
  run.phase = Phase::Fit;
  run.fit_stages();        // 4. per method (and per budget rung)
  if (run.until == Phase::Fit) return std::move(run.res);
  run.phase = Phase::Eval;
  run.eval_stage();        // 5.
  if (run.until == Phase::Eval) return std::move(run.res);
  run.phase = Phase::Report;
  run.report_stage();      // 6.
  return std::move(run.res);
}

}  // namespace cider::eval
