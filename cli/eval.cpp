// cider eval, cider run, cider sweep.
#include <cstdio>
#include <filesystem>
#include <memory>
#include <sstream>

#include "cider/eval/evaluate.h"
#include "cider/eval/pipeline.h"
#include "cider/eval/report.h"
#include "cider/eval/sweep.h"
#include "cider/fit/surface.h"
#include "commands.h"

namespace cider::cli {
namespace {

std::string shown(const nlohmann::json& v, const char* format) {
  if (v.is_null()) return "n/a";
  char b[64];
  std::snprintf(b, sizeof b, format, v.get<double>());
  return b;
}
std::string db(const nlohmann::json& v) { return shown(v, "%.2f dB"); }

void print_eval(const nlohmann::json& r, const std::string& out_dir) {
  const auto& s = r["summary"];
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
              out_dir.c_str(), tm["total"].get<double>(), tm["texel_maps_rendered"].get<size_t>(),
              tm["render"].get<double>(), tm["score"].get<double>());
}

}  // namespace

Command add_eval(CLI::App& app) {
  struct Args {
    std::string capture, fit, filter = "bilinear";
    eval::EvalOptions o;
    bool quiet = false, no_ceiling = false, budget = false;
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = app.add_subcommand("eval", "re-render a capture with a fit's texel maps; score PSNR, errors against the truth, speed");
  c->add_option("capture", a->capture, "capture folder (cider render)")->required()->check(CLI::ExistingDirectory);
  c->add_option("fit", a->fit, "fit folder (cider fit)")->required()->check(CLI::ExistingDirectory);
  c->add_option("--out", a->o.out_dir, "output folder (eval.json, texel_errors.csv, views/)")->required();
  c->add_option("--samples", a->o.samples, "samples file the fit was made from (default: the one fit.json names)");
  c->add_option("--white-level", a->o.white_level, "tone convention: what a white diffuser facing the lamp reads (docs/evaluation.md)")->capture_default_str();
  c->add_option("--texel-filter", a->filter, "re-render texel lookup: bilinear (between atlas texel centres) or nearest")->capture_default_str()
      ->check(CLI::IsMember({"bilinear", "nearest"}));
  c->add_flag("--budget", a->budget, "the error budget: fit the fit's settings to true-camera and perfect samples (in OUT/budget/) and score the five rungs (docs/evaluation.md)");
  c->add_flag("--no-truth-ceiling", a->no_ceiling, "skip the re-render with the true reflectance at the texels");
  c->add_flag("--quiet", a->quiet, "no progress line");
  return {c, [a] {
            eval::EvalOptions& o = a->o;
            o.progress = !a->quiet;
            o.truth_ceiling = !a->no_ceiling;
            o.texel_filter = eval::parse_texel_filter(a->filter, "--texel-filter");
            eval::FitToEvaluate what{a->fit, o.out_dir, std::nullopt};
            if (a->budget) {
              const auto info = fit::read_surface_fit(a->fit).info;
              const std::string samples = o.samples.empty() ? info.value("samples", "") : o.samples;
              what.budget = eval::prepare_budget(a->capture, samples, a->fit,
                                                 (std::filesystem::path(o.out_dir) / "budget").string(), !a->quiet);
            }
            print_eval(eval::evaluate_fits(a->capture, {what}, o).at(0), o.out_dir);
            return 0;
          }};
}

Command add_run(CLI::App& app) {
  struct Args {
    eval::PipelineOptions o;
    std::string methods = "lm,jde,cider", de_objective;
    bool quiet = false, no_plots = false, no_peak_bound = false;
    long long seed = 1;
  };
  auto a = std::make_shared<Args>();
  eval::PipelineOptions& po = a->o;
  const auto presets = fit::preset_names();
  CLI::App* c = app.add_subcommand("run", "the whole pipeline: render, calibrate, resample, fit each method, evaluate, report");
  c->add_option("scene", po.scene, "object scene (glTF 2.0 with the CIDER_lafortune extension)")->required()->check(CLI::ExistingFile);
  c->add_option("--rig", po.rig, "rig description (JSON)")->capture_default_str()->check(CLI::ExistingFile);
  c->add_option("--out", po.out_dir, "output folder (every stage's files, report.md)")->required();
  c->add_option("--methods", a->methods, "comma list of method[:preset][+normals|+auto][@family], method " +
                                             fit::name_list(fit::method_names()) + ", family " + family_names() +
                                             " (default lafortune), e.g. lm,jde,cider,cider+normals,lm@microfacet")
      ->capture_default_str();
  c->add_option("--preset", po.default_preset, "preset of methods that name none (" + fit::name_list(presets) + ")")
      ->capture_default_str()->check(CLI::IsMember(presets));
  c->add_option("--cameras", po.cameras, "resample with the true cameras or the calibrated ones")->capture_default_str()
      ->check(CLI::IsMember({"true", "estimated"}));
  c->add_option("--atlas", po.atlas, "texels per UV unit along u and v")->capture_default_str();
  c->add_option("--normal-noise", po.normal_noise_deg, "perturb the resampler's normals by this angular noise, degrees")->capture_default_str();
  c->add_option("--camera-error-deg", po.camera_error_deg, "turn every camera the resampler uses by exactly this angle, degrees")->capture_default_str();
  c->add_option("--camera-error-mm", po.camera_error_mm, "move every camera centre the resampler uses by exactly this distance, mm")->capture_default_str();
  c->add_option("--noise-gain", po.noise_gain, "sensor noise on, with this gain in electrons per unit radiance (0 = off)")->capture_default_str();
  c->add_option("--max-samples", po.max_samples, "keep at most this many samples per texel (0 = all)");
  c->add_option("--ldr", po.ldr_bits, "LDR sensor on: 8- or 12-bit brackets through the rig's response curve and colour gains, calibrated back to HDR (docs/sensor.md)");
  c->add_option("--spp", po.spp, "override the rig's camera samples per pixel");
  c->add_option("--de-objective", a->de_objective, "precision of the objective DE selects by: float or double (default: each preset's)")
      ->check(CLI::IsMember({"float", "double"}));
  c->add_option("--min-samples", po.min_samples, "texels with fewer samples are not fitted (default 20)");
  c->add_option("--max-generations", po.max_generations, "override the DE presets' generation limit");
  c->add_option("--seed", a->seed, "fit seed")->capture_default_str();
  c->add_option("--white-level", po.white_level, "PSNR tone convention (docs/evaluation.md)")->capture_default_str();
  c->add_option("--texel-filter", po.texel_filter, "re-render texel lookup: bilinear (between atlas texel centres) or nearest")->capture_default_str()
      ->check(CLI::IsMember({"bilinear", "nearest"}));
  c->add_flag("--budget", po.budget, "the error budget: also fit every method to true-camera and perfect samples and score the five rungs (docs/evaluation.md)");
  c->add_flag("--no-plots", a->no_plots, "skip the matplotlib plots");
  c->add_flag("--no-peak-bound", a->no_peak_bound, "fit without the lobe peak bound (docs/fitting.md)");
  c->add_flag("--quiet", a->quiet, "no progress lines");
  return {c, [a] {
            eval::PipelineOptions& o = a->o;
            o.progress = !a->quiet;
            o.plots = !a->no_plots;
            o.peak_bound = !a->no_peak_bound;
            if (!a->de_objective.empty()) o.de_objective = fit::parse_precision(a->de_objective, "--de-objective");
            o.fit_seed = uint64_t(a->seed);
            std::stringstream ms(a->methods);
            for (std::string m; std::getline(ms, m, ',');)
              if (!m.empty()) o.methods.push_back(eval::MethodSpec::parse(m));
            const auto r = eval::run_pipeline(o);
            std::printf("%s\nreport: %s\n", eval::summary_table(r.report).c_str(), r.report_md_path.c_str());
            return 0;
          }};
}

Command add_sweep(CLI::App& app) {
  struct Args {
    std::string config;
    eval::SweepOptions o;
    bool quiet = false, no_plots = false;
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = app.add_subcommand("sweep", "run a study grid (noise, normal error, cameras, texel density, methods, budget, seed)");
  c->add_option("config", a->config, "sweep file (docs/pipeline.md)")->required()->check(CLI::ExistingFile);
  c->add_option("--out", a->o.out_dir, "output folder (sweep.csv, sweep.json, plots/, shared stages)")->required();
  c->add_flag("--no-plots", a->no_plots, "skip the matplotlib plots");
  c->add_flag("--quiet", a->quiet, "no progress lines");
  return {c, [a] {
            a->o.progress = !a->quiet;
            a->o.plots = !a->no_plots;
            const auto r = eval::run_sweep(a->config, a->o);
            std::printf("sweep: %zu rows -> %s/sweep.csv, sweep.json\n", r["rows"].size(), a->o.out_dir.c_str());
            return 0;
          }};
}

}  // namespace cider::cli
