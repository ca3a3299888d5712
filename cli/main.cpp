// cider: the command-line front end. Each subcommand parses options and calls one stage's
// library; all the work lives in the libraries.
#include <tbb/global_control.h>
#include <tbb/info.h>

#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <optional>
#include <sstream>

#include "cider/bench_render.h"
#include "cider/fit/bench_fit.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic_file.h"
#include "cider/capture.h"
#include "cider/error.h"
#include "cider/calibrate.h"
#include "cider/hdr.h"
#include "cider/eval/evaluate.h"
#include "cider/eval/pipeline.h"
#include "cider/eval/report.h"
#include "cider/eval/sweep.h"
#include "cider/resample.h"
#include "cider/rig.h"

namespace {

// Options that override a field of a file: each goes into the file's layout and through the
// file's own checks, so a value the file may not hold is refused with the file's message.
struct Overrides {
  nlohmann::json patch = nlohmann::json::object();
  std::string given;  // "--spp 0 --seed 3", for the message
  template <class T>
  void set(const std::optional<T>& v, const char* option, const char* pointer) {
    if (!v) return;
    patch[nlohmann::json::json_pointer(pointer)] = *v;
    given += std::string(given.empty() ? "" : " ") + option + " " + nlohmann::json(*v).dump();
  }
};

struct RenderArgs {
  std::string scene, rig = "scenes/rig_default.json", out;
  bool resume = false, force = false, quiet = false, noise = false, half = false;
  std::vector<int> views;
  std::optional<int> spp, max_depth;
  std::optional<long long> seed;
  std::optional<double> lamp_radius;
};

void apply_overrides(cider::Rig& rig, const RenderArgs& a) {
  Overrides o;
  o.set(a.spp, "--spp", "/render/spp");
  o.set(a.max_depth, "--max-depth", "/render/max_depth");
  o.set(a.seed, "--seed", "/render/seed");
  o.set(a.lamp_radius, "--lamp-radius", "/lamps/lamp_radius_m");
  if (a.half) o.set(std::optional<bool>(true), "--half", "/render/half_float");
  if (!o.given.empty()) rig = rig.with(o.patch, o.given);
  if (a.noise) rig.sensor.enabled = true;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"cider: synthetic reflectance-measurement rig, recovery and scoring"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string("cider ") + CIDER_VERSION);
  int threads = 0;
  app.add_option("--threads", threads, "worker threads (default: all cores); results do not depend on it");

  RenderArgs ra;
  CLI::App* render = app.add_subcommand("render", "render every capture of a rig into a capture folder");
  render->add_option("scene", ra.scene, "object scene (glTF 2.0 with the CIDER_lafortune extension)")->required()->check(CLI::ExistingFile);
  render->add_option("--rig", ra.rig, "rig description (JSON)")->capture_default_str()->check(CLI::ExistingFile);
  render->add_option("--out", ra.out, "capture folder to write")->required();
  render->add_flag("--resume", ra.resume, "continue an interrupted capture with the same scene and rig");
  render->add_flag("--force", ra.force, "replace a capture made with other settings");
  render->add_option("--views", ra.views, "render only these view indices (turntable * cameras + camera)");
  render->add_option("--spp", ra.spp, "override render.spp (camera samples per pixel)");
  render->add_option("--max-depth", ra.max_depth, "override render.max_depth (1 = direct lighting only)");
  render->add_option("--seed", ra.seed, "override render.seed");
  render->add_option("--lamp-radius", ra.lamp_radius, "override lamps.lamp_radius_m (0 = point lamps)");
  render->add_flag("--noise", ra.noise, "enable the rig's Poisson-Gaussian sensor noise");
  render->add_flag("--half", ra.half, "store captures as half floats");
  render->add_flag("--quiet", ra.quiet, "no progress line");

  CLI::App* bench = app.add_subcommand("bench", "benchmarks (print a table)");
  bench->require_subcommand(1);
  RenderArgs ba;
  ba.scene = "scenes/figurine.gltf";
  int bench_views = 2, repeats = 3, unshared = 11;
  CLI::App* bench_render = bench->add_subcommand("render", "renderer rays/s against raw Embree casts of the same rays");
  bench_render->add_option("--scene", ba.scene, "object scene")->default_val("scenes/figurine.gltf")->check(CLI::ExistingFile);
  bench_render->add_option("--rig", ba.rig, "rig description")->capture_default_str()->check(CLI::ExistingFile);
  bench_render->add_option("--views", bench_views, "number of views to measure (the first N)")->capture_default_str();
  bench_render->add_option("--repeats", repeats, "repetitions per phase (best time kept)")->capture_default_str();
  bench_render->add_option("--unshared-lamps", unshared, "lamps rendered one image at a time for the sharing comparison")->capture_default_str();
  bench_render->add_option("--spp", ba.spp, "override render.spp");
  bench_render->add_option("--max-depth", ba.max_depth, "override render.max_depth");
  bench_render->add_option("--lamp-radius", ba.lamp_radius, "override lamps.lamp_radius_m");
  std::vector<std::string> against;
  bench_render->add_option("--against", against,
                           "also print the capture cost of these scenes next to --scene's (same views and settings)")
      ->check(CLI::ExistingFile);

  // cider fit
  std::string fit_samples, fit_out, fit_method = "cider", fit_preset = "paper-ceramic";
  int fit_lobes = 0;
  std::optional<int> fit_population, fit_generations, fit_stall, fit_min_samples, fit_tile;
  std::optional<long long> fit_seed;
  bool fit_normals = false, fit_resume = false, fit_force = false, fit_quiet = false, fit_polish = false;
  CLI::App* fit = app.add_subcommand("fit", "fit the reflectance model to every texel of a samples file");
  fit->add_option("samples", fit_samples, "samples file (docs/samples-format.md)")->required()->check(CLI::ExistingFile);
  fit->add_option("--out", fit_out, "output folder (fit.json, texels.csv, tiles/)")->required();
  fit->add_option("--method", fit_method, "lm, jde or cider")->capture_default_str()->check(CLI::IsMember({"lm", "jde", "cider"}));
  fit->add_option("--preset", fit_preset, "paper-ceramic, paper-plastic or fast (docs/fitting.md)")
      ->capture_default_str()->check(CLI::IsMember({"paper-ceramic", "paper-plastic", "fast"}));
  fit->add_option("--lobes", fit_lobes, "number of Lafortune lobes, 1 or 2 (default: the preset's)")->check(CLI::Range(1, 2));
  fit->add_flag("--normals", fit_normals, "co-estimate each texel's normal (theta, phi)");
  fit->add_option("--population", fit_population, "override the jDE population");
  fit->add_option("--max-generations", fit_generations, "override the jDE generation limit");
  fit->add_option("--stall", fit_stall, "override the generations without improvement before stopping (0 = never)");
  fit->add_flag("--polish", fit_polish, "polish the best DE individual with LM");
  std::optional<int> fit_polish_every;
  fit->add_option("--polish-every", fit_polish_every, "LM-polish the DE's best every N generations, stop when that stops improving (0 = off; default: the preset's)");
  std::optional<int> fit_polish_patience;
  fit->add_option("--polish-patience", fit_polish_patience, "polishes in a row without improvement before stopping (default: the preset's)");
  std::string fit_de_objective;
  fit->add_option("--de-objective", fit_de_objective, "precision of the objective DE selects by: float or double (default: the preset's)")
      ->check(CLI::IsMember({"float", "double"}));
  bool fit_peak_bound = false;
  fit->add_flag("--peak-bound", fit_peak_bound, "hold each lobe's peak at most (n + 2) / (2 pi) (docs/fitting.md)");
  fit->add_option("--min-samples", fit_min_samples, "texels with fewer samples are not fitted (default 20)");
  fit->add_option("--tile", fit_tile, "texels per tile (one CIDER case base per tile; default 64)");
  fit->add_option("--seed", fit_seed, "seed of every random choice (default 1)")->check(CLI::NonNegativeNumber);
  fit->add_flag("--resume", fit_resume, "continue an interrupted fit with the same samples and settings");
  fit->add_flag("--force", fit_force, "replace a fit of other samples or settings (with --resume: only then)");
  fit->add_flag("--quiet", fit_quiet, "no progress line");

  // cider calibrate
  std::string cal_capture;
  int cal_min_points = 40;
  CLI::App* calibrate = app.add_subcommand("calibrate", "estimate every camera's pose from the capture's calibration session");
  calibrate->add_option("capture", cal_capture, "capture folder (cider render)")->required()->check(CLI::ExistingDirectory);
  calibrate->add_option("--min-points", cal_min_points, "fewest board corners a camera must show")->capture_default_str();

  // cider resample
  std::string rs_capture, rs_out;
  cider::ResampleOptions rso;
  bool rs_quiet = false, rs_force = false;
  CLI::App* resample = app.add_subcommand("resample", "project every capture onto the mesh's texels and write a samples file");
  resample->add_option("capture", rs_capture, "capture folder (cider render)")->required()->check(CLI::ExistingDirectory);
  resample->add_option("--out", rs_out, "samples file to write (docs/samples-format.md)")->required();
  resample->add_option("--cameras", rso.cameras, "true (the manifest's) or estimated (from cider calibrate)")->capture_default_str();
  resample->add_option("--atlas", rso.texels.atlas_resolution, "texels per UV unit along u and v (meshes with UVs)")->capture_default_str();
  resample->add_option("--patch-texel", rso.texels.patch_texel_size, "texel size in m of per-triangle patches (meshes without UVs)")->capture_default_str();
  resample->add_option("--min-cos", rso.min_cos, "drop samples with cos(theta_i) or cos(theta_r) below this")->capture_default_str();
  resample->add_option("--saturation", rso.saturation, "drop samples with a pixel value >= this (0: the rig's full well, if any)")->capture_default_str();
  resample->add_option("--normal-noise", rso.normal_noise_deg, "perturb the normals the resampler uses, degrees (study axis)")->capture_default_str();
  resample->add_option("--camera-error-deg", rso.camera_error_deg, "turn every camera by exactly this angle, degrees (calibration-error study axis)")->capture_default_str();
  resample->add_option("--camera-error-mm", rso.camera_error_mm, "move every camera centre by exactly this distance, mm (calibration-error study axis)")->capture_default_str();
  resample->add_option("--seed", rso.seed, "seed of the normal noise and the camera error directions")->capture_default_str();
  resample->add_flag("--include-held-out", rso.include_held_out, "also sample the held-out captures");
  resample->add_option("--max-samples", rso.max_samples, "keep at most this many samples per texel (a deterministic subset; 0 = all)")->capture_default_str();
  resample->add_flag("--true-radiance", rso.true_radiance, "with LDR brackets: resample the true radiance (images/) instead of the calibrated hdr/");
  resample->add_flag("--quiet", rs_quiet, "no progress line");
  resample->add_flag("--force", rs_force, "replace an existing samples file");

  // cider eval
  std::string ev_capture, ev_fit;
  cider::eval::EvalOptions evo;
  bool ev_quiet = false, ev_no_ceiling = false, ev_budget = false;
  std::string ev_filter = "bilinear";
  CLI::App* eval = app.add_subcommand("eval", "re-render a capture with a fit's texel maps; score PSNR, errors against the truth, speed");
  eval->add_option("capture", ev_capture, "capture folder (cider render)")->required()->check(CLI::ExistingDirectory);
  eval->add_option("fit", ev_fit, "fit folder (cider fit)")->required()->check(CLI::ExistingDirectory);
  eval->add_option("--out", evo.out_dir, "output folder (eval.json, texel_errors.csv, views/)")->required();
  eval->add_option("--samples", evo.samples, "samples file the fit was made from (default: the one fit.json names)");
  eval->add_option("--white-level", evo.white_level, "tone convention: what a white diffuser facing the lamp reads (docs/evaluation.md)")->capture_default_str();
  eval->add_option("--texel-filter", ev_filter, "re-render texel lookup: bilinear (between atlas texel centres) or nearest")->capture_default_str()
      ->check(CLI::IsMember({"bilinear", "nearest"}));
  eval->add_flag("--budget", ev_budget, "the error budget: fit the fit's settings to true-camera and perfect samples (in OUT/budget/) and score the five rungs (docs/evaluation.md)");
  eval->add_flag("--no-truth-ceiling", ev_no_ceiling, "skip the re-render with the true reflectance at the texels");
  eval->add_flag("--quiet", ev_quiet, "no progress line");

  // cider run
  cider::eval::PipelineOptions po;
  std::string run_methods = "lm,jde,cider";
  bool run_quiet = false, run_no_plots = false;
  long long run_seed = 1;
  CLI::App* run = app.add_subcommand("run", "the whole pipeline: render, calibrate, resample, fit each method, evaluate, report");
  run->add_option("scene", po.scene, "object scene (glTF 2.0 with the CIDER_lafortune extension)")->required()->check(CLI::ExistingFile);
  run->add_option("--rig", po.rig, "rig description (JSON)")->capture_default_str()->check(CLI::ExistingFile);
  run->add_option("--out", po.out_dir, "output folder (every stage's files, report.md)")->required();
  run->add_option("--methods", run_methods, "comma list of method[:preset][+normals], e.g. lm,jde,cider,cider+normals")->capture_default_str();
  run->add_option("--preset", po.default_preset, "preset of methods that name none (paper-ceramic, paper-plastic, fast)")->capture_default_str()
      ->check(CLI::IsMember({"paper-ceramic", "paper-plastic", "fast"}));
  run->add_option("--cameras", po.cameras, "resample with the true cameras or the calibrated ones")->capture_default_str()
      ->check(CLI::IsMember({"true", "estimated"}));
  run->add_option("--atlas", po.atlas, "texels per UV unit along u and v")->capture_default_str();
  run->add_option("--normal-noise", po.normal_noise_deg, "perturb the resampler's normals by this angular noise, degrees")->capture_default_str();
  run->add_option("--camera-error-deg", po.camera_error_deg, "turn every camera the resampler uses by exactly this angle, degrees")->capture_default_str();
  run->add_option("--camera-error-mm", po.camera_error_mm, "move every camera centre the resampler uses by exactly this distance, mm")->capture_default_str();
  run->add_option("--noise-gain", po.noise_gain, "sensor noise on, with this gain in electrons per unit radiance (0 = off)")->capture_default_str();
  run->add_option("--max-samples", po.max_samples, "keep at most this many samples per texel (0 = all)");
  run->add_option("--ldr", po.ldr_bits, "LDR sensor on: 8- or 12-bit brackets through the rig's response curve and colour gains, calibrated back to HDR (docs/sensor.md)");
  run->add_option("--spp", po.spp, "override the rig's camera samples per pixel");
  std::string run_de_objective;
  run->add_option("--de-objective", run_de_objective, "precision of the objective DE selects by: float or double (default: each preset's)")
      ->check(CLI::IsMember({"float", "double"}));
  run->add_option("--min-samples", po.min_samples, "texels with fewer samples are not fitted (default 20)");
  run->add_option("--max-generations", po.max_generations, "override the DE presets' generation limit");
  run->add_option("--seed", run_seed, "fit seed")->capture_default_str();
  run->add_option("--white-level", po.white_level, "PSNR tone convention (docs/evaluation.md)")->capture_default_str();
  run->add_option("--texel-filter", po.texel_filter, "re-render texel lookup: bilinear (between atlas texel centres) or nearest")->capture_default_str()
      ->check(CLI::IsMember({"bilinear", "nearest"}));
  run->add_flag("--budget", po.budget, "the error budget: also fit every method to true-camera and perfect samples and score the five rungs (docs/evaluation.md)");
  run->add_flag("--no-plots", run_no_plots, "skip the matplotlib plots");
  bool run_no_peak_bound = false;
  run->add_flag("--no-peak-bound", run_no_peak_bound, "fit without the lobe peak bound (docs/fitting.md)");
  run->add_flag("--quiet", run_quiet, "no progress lines");

  // cider sweep
  std::string sweep_config;
  cider::eval::SweepOptions swo;
  bool sweep_quiet = false, sweep_no_plots = false;
  CLI::App* sweep = app.add_subcommand("sweep", "run a study grid (noise, normal error, cameras, texel density, methods, budget, seed)");
  sweep->add_option("config", sweep_config, "sweep file (docs/pipeline.md)")->required()->check(CLI::ExistingFile);
  sweep->add_option("--out", swo.out_dir, "output folder (sweep.csv, sweep.json, plots/, shared stages)")->required();
  sweep->add_flag("--no-plots", sweep_no_plots, "skip the matplotlib plots");
  sweep->add_flag("--quiet", sweep_quiet, "no progress lines");

  // cider samples synth
  CLI::App* samples = app.add_subcommand("samples", "samples-file tools");
  samples->require_subcommand(1);
  std::string synth_out;
  int synth_grid = 16, synth_lobes = 2;
  double synth_noise = 0;
  long long synth_seed = 1;
  CLI::App* synth = samples->add_subcommand("synth", "write a synthetic samples file with known parameters (no rendering)");
  synth->add_option("--out", synth_out, "samples file to write")->required();
  synth->add_option("--grid", synth_grid, "grid x grid texels")->capture_default_str()->check(CLI::Range(1, 4096));
  synth->add_option("--lobes", synth_lobes, "lobes of the ground truth")->capture_default_str()->check(CLI::Range(1, 2));
  synth->add_option("--noise", synth_noise, "relative Gaussian noise on each observation")->capture_default_str();
  synth->add_option("--seed", synth_seed, "noise seed")->capture_default_str();

  // cider bench fit
  cider::fit::FitBenchOptions fbo;
  std::string fb_parts = "all";
  CLI::App* bench_fit = bench->add_subcommand("fit", "objective throughput, LM against TinySolver, methods on a synthetic surface");
  bench_fit->add_option("--grid", fbo.grid, "grid x grid texels for the surface part")->capture_default_str();
  bench_fit->add_option("--runs", fbo.runs, "method:preset[+normals] pairs for the surface part")->capture_default_str();
  bench_fit->add_option("--parts", fb_parts, "all (throughput, lm, surface), or a comma list of throughput, lm, surface, cider")
      ->capture_default_str();
  bench_fit->add_option("--samples", fbo.samples, "samples file for the cider part (default: the synthetic surface)")
      ->check(CLI::ExistingFile);
  bench_fit->add_flag("--normals", fbo.normals, "the cider part with the normal co-estimated");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0) limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, threads);
  int used_threads = threads > 0 ? threads : tbb::info::default_concurrency();

  try {
    if (render->parsed()) {
      cider::Rig rig = cider::Rig::load(ra.rig);
      apply_overrides(rig, ra);
      cider::CaptureOptions opt;
      opt.out_dir = ra.out;
      opt.resume = ra.resume;
      opt.force = ra.force;
      opt.progress = !ra.quiet;
      opt.only_views = ra.views;
      cider::CaptureSummary s = cider::render_capture(ra.scene, rig, opt);
      std::printf("render: %d views rendered (%d already done), %d images -> %s\n", s.views_rendered, s.views_skipped,
                  s.images_written, ra.out.c_str());
      std::printf("render: load %.2f s, render %.2f s, write %.2f s, total %.2f s; %.2f Mrays (%.2f Mrays/s)\n",
                  s.seconds_load, s.seconds_render, s.seconds_write, s.seconds_total, s.rays.total() * 1e-6,
                  s.seconds_render > 0 ? s.rays.total() * 1e-6 / s.seconds_render : 0.0);
    } else if (calibrate->parsed()) {
      const nlohmann::json cal_manifest = cider::load_manifest(cal_capture);
      if (cal_manifest.contains("ldr")) {
        cider::SensorCalibration s = cider::calibrate_sensor(cal_capture);
        for (const auto& c : s.cameras) {
          char radiance[64] = "not measured (merged by an earlier run)";
          if (std::isfinite(c.radiance_median_error)) std::snprintf(radiance, sizeof radiance, "%.4f", c.radiance_median_error);
          std::printf("sensor camera %d: response shape error median %.4f (worst %.4f), gain ratio error %.4f, HDR "
                      "radiance median rel. error %s, %zu saturated pixel channels\n",
                      c.camera, c.response_median_error, c.response_worst_error, c.gain_ratio_error, radiance, c.saturated);
        }
        std::printf("sensor: %d HDR images merged (%d kept) -> %s in %.2f s\n", s.merged, s.kept, s.path.c_str(),
                    s.seconds);
        if (!cal_manifest.contains("calibration")) return 0;  // no checker-cube session: poses not estimated
      }
      auto r = cider::calibrate_capture(cal_capture, cal_min_points);
      std::printf("| camera | images | boards (rejected) | points | reprojection RMS (px) | corner error vs truth (px) | rotation error (deg) | translation error (mm) | camera centre error (mm) |\n|---|---|---|---|---|---|---|---|---|\n");
      int failed = 0;
      for (const auto& c : r.cameras) {
        if (!c.ok) {
          std::printf("| %d | failed: %s | | | | | | | |\n", c.camera, c.problem.c_str());
          ++failed;
          continue;
        }
        std::printf("| %d | %d | %d (%d) | %d | %.4f | %.4f | %.5f | %.4f | %.4f |\n", c.camera, c.images_used, c.boards,
                    c.boards_rejected, c.points, c.reprojection_rms_px, c.corner_error_true_px, c.rotation_error_deg,
                    c.translation_error_mm, c.center_error_mm);
      }
      std::printf("calibrate: %s in %.2f s (thread time: detector %.2f s, grid lines %.2f s, poses %.2f s)\n",
                  r.path.c_str(), r.seconds, r.seconds_detect, r.seconds_refine, r.seconds_pose);
      if (failed) {
        std::fprintf(stderr, "cider: error: %d camera(s) could not be calibrated (see above)\n", failed);
        return 1;
      }
    } else if (resample->parsed()) {
      rso.progress = !rs_quiet;
      rso.validate("cider resample");
      if (std::filesystem::exists(rs_out) && !rs_force)
        throw cider::Error(rs_out, "exists; pass --force to replace it");
      auto s = cider::resample_capture(rs_capture, rs_out, rso);
      std::printf("resample: %zu texels, %zu samples (%zu texels with fewer than 20) -> %s in %.2f s\n", s.texels, s.samples,
                  s.texels_below_min, rs_out.c_str(), s.seconds);
      for (const std::string& w : s.warnings) std::fprintf(stderr, "resample: warning: %s\n", w.c_str());
      std::printf("resample: samples per texel, bins of 25: ");
      for (size_t b = 0; b < s.histogram.size(); ++b)
        if (s.histogram[b]) std::printf("[%zu-%zu): %zu  ", 25 * b, 25 * b + 25, s.histogram[b]);
      std::printf("\n");
    } else if (fit->parsed()) {
      cider::fit::FitSettings fs = cider::fit::preset(fit_preset, cider::fit::parse_method(fit_method));
      if (fit_lobes > 0) fs.model.lobes = fit_lobes;
      fs.model.normals = fit_normals;
      // Each option replaces its field; the settings are then checked as a fit.json's are.
      std::string given;
      auto take = [&](const auto& v, auto& field, const char* option) {
        if (!v) return;
        field = *v;
        given += std::string(given.empty() ? "" : " ") + option + " " + std::to_string(*v);
      };
      take(fit_population, fs.jde.population, "--population");
      take(fit_generations, fs.jde.max_generations, "--max-generations");
      take(fit_stall, fs.jde.stall_generations, "--stall");
      take(fit_polish_every, fs.polish_every, "--polish-every");
      take(fit_polish_patience, fs.polish_patience, "--polish-patience");
      take(fit_min_samples, fs.min_samples, "--min-samples");
      take(fit_tile, fs.tile_texels, "--tile");
      if (fit_seed) fs.seed = uint64_t(*fit_seed);
      if (fit_polish) fs.polish = true;
      if (!fit_de_objective.empty()) fs.de_objective = cider::fit::parse_precision(fit_de_objective, "--de-objective");
      if (fit_peak_bound) fs.model.peak_bound = true;
      fs.validate(given.empty() ? "fit preset " + fit_preset : given);
      cider::fit::SurfaceFitOptions o{.out_dir = fit_out, .resume = fit_resume, .force = fit_force, .progress = !fit_quiet};
      auto s = cider::fit::fit_samples_file(fit_samples, fs, o);
      std::printf("fit: %zu texels (%zu fitted now, %zu with too few samples, %zu tiles were already done) -> %s\n",
                  s.texels, s.fitted, s.too_few, s.tiles_done_before, fit_out.c_str());
      if (s.poor_fit || s.underdetermined || s.lobe_unobserved)
        std::printf("fit: of the fitted, %zu with a lobe no sample saw near its peak, %zu poor fits (residual RMS above "
                    "%.1f x the samples' RMS), %zu underdetermined (fewer residuals than parameters): status column "
                    "of texels.csv\n",
                    s.lobe_unobserved, s.poor_fit, cider::fit::kPoorFitRatio, s.underdetermined);
      std::printf("fit: %s %s (%s), %.2f s, %llu objective evaluations\n", fit_method.c_str(), fit_preset.c_str(),
                  fs.model.describe().c_str(), s.seconds, (unsigned long long)s.evaluations);
    } else if (eval->parsed()) {
      evo.progress = !ev_quiet;
      evo.truth_ceiling = !ev_no_ceiling;
      evo.texel_filter = cider::eval::parse_texel_filter(ev_filter, "--texel-filter");
      cider::eval::FitToEvaluate what{ev_fit, evo.out_dir, std::nullopt};
      if (ev_budget) {
        const auto info = cider::fit::read_surface_fit(ev_fit).info;
        const std::string samples = evo.samples.empty() ? info.value("samples", "") : evo.samples;
        what.budget = cider::eval::prepare_budget(ev_capture, samples, ev_fit,
                                                  (std::filesystem::path(evo.out_dir) / "budget").string(), !ev_quiet);
      }
      auto r = cider::eval::evaluate_fits(ev_capture, {what}, evo).at(0);
      const auto& s = r["summary"];
      auto shown = [](const nlohmann::json& v, const char* format) {
        if (v.is_null()) return std::string("n/a");
        char b[64];
        std::snprintf(b, sizeof b, format, v.get<double>());
        return std::string(b);
      };
      auto db = [&](const nlohmann::json& v) { return shown(v, "%.2f dB"); };
      std::printf("eval: PSNR train %s (reachable %s, truth at points %s), held-out %s (reachable %s, truth at points %s)\n",
                  db(s["psnr_train_db"]).c_str(), db(s["psnr_train_reachable_db"]).c_str(),
                  db(s["psnr_train_truth_at_texels_db"]).c_str(), db(s["psnr_heldout_db"]).c_str(),
                  db(s["psnr_heldout_reachable_db"]).c_str(), db(s["psnr_heldout_truth_at_texels_db"]).c_str());
      if (r.contains("budget") && r["budget"].contains("rungs"))
        for (const char* rung : {"truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras", "as_measured"})
          std::printf("eval: budget %-16s %s / %s\n", rung, db(r["budget"]["rungs"][rung]["psnr_train_db"]).c_str(),
                      db(r["budget"]["rungs"][rung]["psnr_heldout_db"]).c_str());
      std::printf("eval: BRDF relative RMS error median %s (observed directions %s), p90 %s over %zu texels; normal error median %s\n",
                  shown(s["brdf_relative_rmse"], "%.3g").c_str(), shown(s["brdf_relative_rmse_observed"], "%.3g").c_str(),
                  shown(s["brdf_relative_rmse_p90"], "%.3g").c_str(), r["truth"]["texels_scored"].get<size_t>(),
                  shown(s["normal_error_deg"], "%.3f deg").c_str());
      const auto& tm = r["timings_s"];
      std::printf("eval: -> %s/eval.json in %.2f s (render of %zu texel maps %.2f s, reading and scoring %.2f s)\n",
                  evo.out_dir.c_str(), tm["total"].get<double>(), tm["texel_maps_rendered"].get<size_t>(),
                  tm["render"].get<double>(), tm["score"].get<double>());
    } else if (run->parsed()) {
      po.progress = !run_quiet;
      po.plots = !run_no_plots;
      po.peak_bound = !run_no_peak_bound;
      if (!run_de_objective.empty()) po.de_objective = cider::fit::parse_precision(run_de_objective, "--de-objective");
      po.fit_seed = uint64_t(run_seed);
      std::stringstream ms(run_methods);
      for (std::string m; std::getline(ms, m, ',');)
        if (!m.empty()) po.methods.push_back(cider::eval::MethodSpec::parse(m));
      auto r = cider::eval::run_pipeline(po);
      std::printf("%s\nreport: %s\n", cider::eval::summary_table(r.report).c_str(), r.report_md_path.c_str());
    } else if (sweep->parsed()) {
      swo.progress = !sweep_quiet;
      swo.plots = !sweep_no_plots;
      auto r = cider::eval::run_sweep(sweep_config, swo);
      std::printf("sweep: %zu rows -> %s/sweep.csv, sweep.json\n", r["rows"].size(), swo.out_dir.c_str());
    } else if (synth->parsed()) {
      auto f = cider::fit::synthetic_samples_file(synth_grid, synth_grid, synth_lobes, synth_noise, uint64_t(synth_seed));
      cider::fit::write_samples(synth_out, f);
      std::printf("samples: %zu texels, %zu samples -> %s (truth in the header)\n", f.texels.size(), f.samples.size(),
                  synth_out.c_str());
    } else if (bench_fit->parsed()) {
      if (fb_parts != "all") {
        fbo.throughput = fb_parts.find("throughput") != std::string::npos;
        fbo.lm_peer = fb_parts.find("lm") != std::string::npos;
        fbo.surface = fb_parts.find("surface") != std::string::npos;
        fbo.cider = fb_parts.find("cider") != std::string::npos;
      }
      cider::fit::bench_fit(std::cout, fbo);
    } else if (bench_render->parsed()) {
      cider::Rig rig = cider::Rig::load(ba.rig);
      apply_overrides(rig, ba);
      std::vector<int> views;
      for (int v = 0; v < std::min(bench_views, rig.view_count()); ++v) views.push_back(v);
      cider::RenderBenchResult r = cider::bench_render(ba.scene, rig, views, repeats, unshared);
      cider::print_render_bench(std::cout, r, rig, used_threads);
      if (!against.empty()) {
        std::vector<cider::SceneCost> costs{cider::scene_cost(ba.scene, rig, views, repeats)};
        for (const std::string& s : against) costs.push_back(cider::scene_cost(s, rig, views, repeats));
        std::cout << "\n";
        cider::print_scene_costs(std::cout, costs, rig, used_threads);
      }
    }
  } catch (const cider::Error& e) {
    std::fprintf(stderr, "cider: error: %s\n", e.what());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cider: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
