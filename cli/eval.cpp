// cider eval, cider run, cider sweep.
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <sstream>

#include "cider/error.h"
#include "cider/eval/evaluate.h"
#include "cider/eval/pipeline.h"
#include "cider/eval/refine.h"
#include "cider/eval/report.h"
#include "cider/eval/slurm.h"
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

Command add_refine(CLI::App& app) {
  struct Args {
    std::string capture, fit, out, samples;
    fit::FitSettings::Refine r;
    eval::RefineOptions o;
    bool quiet = false, objective_only = false;
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = app.add_subcommand(
      "refine", "refine a finished fit against what each pixel measures (image-space refinement, docs/fitting.md)");
  c->add_option("capture", a->capture, "capture folder the samples were read from (cider render)")->required()
      ->check(CLI::ExistingDirectory);
  c->add_option("fit", a->fit, "the per-texel fit to refine (cider fit)")->required()->check(CLI::ExistingDirectory);
  c->add_option("--out", a->out, "output folder: a fit folder (fit.json, texels.csv) for cider eval");
  c->add_option("--samples", a->samples, "samples file the fit was made from (default: the one fit.json names)");
  c->add_option("--iterations", a->r.iterations, "relaxed sweeps (the fixed point through the per-texel model)")->capture_default_str();
  c->add_option("--pixel-sweeps", a->r.pixel_sweeps, "sweeps after them of each texel's LM on its block of the pixel objective")
      ->capture_default_str();
  c->add_option("--pixel-lm-iterations", a->r.pixel_lm_iterations, "LM iterations of each texel's block per pixel sweep")
      ->capture_default_str();
  c->add_option("--joint-iterations", a->r.joint_iterations,
                "LM iterations after the sweeps over every texel at once on the pixel objective")->capture_default_str();
  c->add_option("--quadrature", a->r.quadrature, "each pixel the mean over Q x Q points of its box; 0: over the capture's own camera rays (an oracle: it reads the render seed)")->capture_default_str();
  c->add_option("--relaxation", a->r.relaxation, "step on the read residual, in (0, 2]")->capture_default_str();
  c->add_option("--lm-iterations", a->r.lm_iterations, "LM iterations of each texel's refit per relaxed sweep")
      ->capture_default_str();
  c->add_option("--check-views", a->r.check_views,
                "every K-th view's samples check the steps instead of being refitted to (0: none)")->capture_default_str();
  c->add_flag("--force", a->o.force, "replace a fit already in --out");
  c->add_option("--start-from", a->o.start_from,
                "a study: start from another fit of the same texels (e.g. the budget's perfect-samples fit) instead of FIT's parameters")
      ->check(CLI::ExistingDirectory);
  c->add_flag("--objective-only", a->objective_only,
              "print the refinement's objective of FIT (any fit of the samples, refined or not) and exit");
  c->add_flag("--quiet", a->quiet, "no progress lines");
  return {c, [a] {
            const auto info = fit::read_surface_fit(a->fit).info;
            const std::string samples = a->samples.empty() ? info.value("samples", "") : a->samples;
            if (a->objective_only) {
              const eval::RefineObjective ob =
                  eval::refine_objective(a->capture, samples, a->fit, a->r.quadrature, a->r.check_views);
              std::printf("refine: objective of %s: %.9g (check views %.9g)\n", a->fit.c_str(), ob.total, ob.check);
              return 0;
            }
            if (a->out.empty()) throw Error("refine", "--out is required (the refined fit's folder)");
            fit::FitSettings s =
                fit::FitSettings::from_json(info.at("settings"), (std::filesystem::path(a->fit) / "fit.json").string());
            if (s.refine.enabled) throw Error(a->fit, "is a refined fit already: refine the fit it was made from");
            s.refine = a->r;
            s.refine.enabled = true;
            a->o.progress = !a->quiet;
            const eval::RefineSummary r = eval::refine_fit(a->capture, samples, a->fit, a->out, s, a->o);
            std::printf("refine: %zu texels, %zu samples, %zu pixels (%zu points): objective %.6g -> %.6g (%s) in %.1f s -> %s\n",
                        r.texels, r.samples, r.pixels, r.points, r.objective.front(), r.objective.back(),
                        r.stopped.c_str(), r.seconds, a->out.c_str());
            return 0;
          }};
}

Command add_eval(CLI::App& app) {
  struct Args {
    std::string capture, fit, filter = "bilinear", shard;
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
  c->add_option("--shard", a->shard,
                "I/N: score only view v with v mod N = I, beside the other shards' processes; an eval without --shard "
                "then merges them (docs/pipeline.md)");
  c->add_flag("--quiet", a->quiet, "no progress line");
  return {c, [a] {
            eval::EvalOptions& o = a->o;
            o.progress = !a->quiet;
            if (!a->shard.empty()) o.shard = Shard::parse(a->shard, "--shard");
            if (!o.shard.whole() && a->budget)
              throw Error("--shard", "cannot be combined with --budget here (every shard would fit the rungs); use "
                                     "cider run --budget, whose fit stage shards the rungs' fits too");
            o.truth_ceiling = !a->no_ceiling;
            o.texel_filter = eval::parse_texel_filter(a->filter, "--texel-filter");
            eval::FitToEvaluate what{a->fit, o.out_dir, std::nullopt};
            if (a->budget) {
              const auto info = fit::read_surface_fit(a->fit).info;
              const std::string samples = o.samples.empty() ? info.value("samples", "") : o.samples;
              what.budget = eval::prepare_budget(a->capture, samples, a->fit,
                                                 (std::filesystem::path(o.out_dir) / "budget").string(), !a->quiet);
            }
            const auto results = eval::evaluate_fits(a->capture, {what}, o);
            if (!o.shard.whole()) {
              std::printf("eval: shard %s -> %s/shards/ (not merged)\n", o.shard.to_string().c_str(), o.out_dir.c_str());
              return 0;
            }
            print_eval(results.at(0), o.out_dir);
            return 0;
          }};
}

// --slurm and its options, of `cider run` and `cider sweep` (cider/eval/slurm.h).
struct SlurmArgs {
  eval::SlurmOptions o;
  int shards = 0;
  bool dry_run = false;
  CLI::App* app = nullptr;
  void add_to(CLI::App* c) {
    app = c;
    c->add_option("--slurm", shards,
                  "submit to Slurm as job arrays of N shards per long stage (render, fit, eval) with a merge job "
                  "after each; scripts and logs in OUT/slurm/ (docs/pipeline.md)")
        ->check(whole_number(1, 100000, ""));
    c->add_option("--slurm-cpus", o.cpus, "cores per Slurm task (and its --threads)")->capture_default_str();
    c->add_option("--slurm-mem", o.mem_mb, "memory per Slurm task, MB (default: estimated from the rig, docs/pipeline.md)");
    c->add_option("--slurm-time", o.time_limit, "time limit per Slurm task (sbatch --time)");
    c->add_option("--slurm-partition", o.partition, "Slurm partition");
    c->add_option("--slurm-sbatch-arg", o.sbatch_args, "another sbatch option for every job, e.g. --slurm-sbatch-arg=--account=lab");
    c->add_flag("--slurm-wait", o.wait, "return only when every job has finished (sbatch --wait on the last)");
    c->add_flag("--slurm-dry-run", dry_run, "print the job scripts and the submission; write and submit nothing");
  }
  // Throws when a --slurm-* option was given without --slurm (it would run locally instead).
  void check_given() const {
    if (shards > 0) return;
    for (const char* name : {"--slurm-cpus", "--slurm-mem", "--slurm-time", "--slurm-partition", "--slurm-sbatch-arg",
                             "--slurm-wait", "--slurm-dry-run"})
      if (app->count(name) > 0)
        throw Error(name, "needs --slurm N (the shard count of the jobs); without it nothing would go to Slurm");
  }
  // Writes and submits (or prints) the jobs; the exit status of the submission.
  int run(const Globals& g, const std::string& out_dir, const std::string& until, const std::string& shard,
          int estimated_mem_mb) {
    if (until != "report" || !shard.empty())
      throw Error("--slurm", "cannot be combined with --until or --shard: the jobs run every stage and shard");
    o.shards = shards;
    if (!std::filesystem::exists(g.executable))
      throw Error("--slurm", "the job scripts would call " + g.executable + ", which does not exist");
    if (o.mem_mb == 0) o.mem_mb = estimated_mem_mb;
    const eval::SlurmPlan plan = eval::plan_slurm(g.executable,
                                                  eval::strip_slurm_args(g.args), out_dir,
                                                  std::filesystem::current_path().string(), o);
    if (dry_run) {
      for (const eval::SlurmJob& j : plan.jobs) std::printf("==> %s/%s.sbatch <==\n%s\n", plan.dir.c_str(), j.name.c_str(), j.script.c_str());
      std::printf("==> %s/submit.sh <==\n%s", plan.dir.c_str(), plan.submit.c_str());
      return 0;
    }
    eval::write_slurm(plan);
    std::printf("slurm: %zu jobs written to %s; submitting\n", plan.jobs.size(), plan.dir.c_str());
    std::fflush(stdout);
    const int status = eval::submit_slurm(plan);
    if (status != 0) std::fprintf(stderr, "slurm: submission ended with status %d (logs: %s/logs/)\n", status, plan.dir.c_str());
    return status;
  }
};

// What a run or sweep that stopped before its report says (--until, --shard).
static void print_stages_done(const char* what, const std::string& until, const Shard& shard, const std::string& out) {
  std::printf("%s: stages up to %s%s done -> %s\n", what, until.c_str(),
              shard.whole() ? "" : (" (shard " + shard.to_string() + ", not merged)").c_str(), out.c_str());
}

// --until and --shard of `cider run` and `cider sweep` (docs/pipeline.md).
static void add_stage_options(CLI::App* c, std::string& until, std::string& shard) {
  c->add_option("--until", until, "run the stages up to this one: render, resample (with calibration), fit, eval or report")
      ->capture_default_str()->check(CLI::IsMember({"render", "resample", "fit", "eval", "report"}));
  c->add_option("--shard", shard,
                "I/N: run only shard I of N of stage --until (render, fit or eval), beside the other shards' processes; "
                "the stages before it must be finished, and a later run without --shard merges (docs/pipeline.md)");
}

Command add_run(CLI::App& app, const Globals& g) {
  struct Args {
    eval::PipelineOptions o;
    SlurmArgs slurm;
    std::string methods = "lm,jde,cider", de_objective, shard;
    bool quiet = false, no_plots = false, no_peak_bound = false;
    long long seed = 1;
  };
  auto a = std::make_shared<Args>();
  eval::PipelineOptions& po = a->o;
  const auto presets = fit::preset_names();
  CLI::App* c = app.add_subcommand("run", "the whole pipeline: render, calibrate, resample, fit each method, evaluate, report");
  c->add_option("scene", po.scene, "object scene (glTF 2.0 with the CIDER_lafortune extension)")->required()->check(CLI::ExistingFile);
  c->add_option("--rig", po.rig, "rig description (JSON; default: the bundled scenes/rig_default.json)")->check(CLI::ExistingFile);
  c->add_option("--out", po.out_dir, "output folder (every stage's files, report.md)")->required();
  c->add_option("--methods", a->methods, "comma list of method[:preset][+normals|+auto][+share][+refine][@family], method " +
                                             fit::name_list(fit::method_names()) + ", family " + family_names() +
                                             " (default lafortune), e.g. lm,jde,cider,cider+normals,lm@microfacet, "
                                             "mslm:fast+normals+share+refine (cider methods lists the suffixes)")
      ->capture_default_str();
  c->add_option("--preset", po.default_preset, "preset of methods that name none (" + fit::name_list(presets) + ")")
      ->capture_default_str()->check(CLI::IsMember(presets));
  c->add_option("--cameras", po.cameras, "resample with the true cameras or the calibrated ones")->capture_default_str()
      ->check(CLI::IsMember({"true", "estimated"}));
  c->add_option("--atlas", po.atlas, "texels per UV unit along u and v; auto (or 0): a texel two pixel footprints wide (not yet validated: docs/fitting.md, Resolution)")
      ->transform(CLI::Transformer(std::map<std::string, std::string>{{"auto", "0"}}))
      ->capture_default_str();
  c->add_option("--patch-texel", po.patch_texel_m,
                "texel size in m of the surface patches of meshes without UVs (a texel per about M x M; 0: two pixel footprints at the object)")
      ->capture_default_str();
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
  c->add_option("--seed", a->seed, "fit seed")->capture_default_str()->check(seed_check());
  c->add_option("--white-level", po.white_level, "PSNR tone convention (docs/evaluation.md)")->capture_default_str();
  c->add_option("--texel-filter", po.texel_filter, "re-render texel lookup: bilinear (between atlas texel centres) or nearest")->capture_default_str()
      ->check(CLI::IsMember({"bilinear", "nearest"}));
  c->add_flag("--budget", po.budget, "the error budget: also fit every method to true-camera and perfect samples and score the five rungs (docs/evaluation.md)");
  c->add_flag("--no-plots", a->no_plots, "skip the matplotlib plots");
  c->add_flag("--no-peak-bound", a->no_peak_bound, "fit without the lobe peak bound (docs/fitting.md)");
  add_stage_options(c, po.until, a->shard);
  a->slurm.add_to(c);
  c->add_flag("--quiet", a->quiet, "no progress lines");
  return {c, [a, &g] {
            eval::PipelineOptions& o = a->o;
            if (!a->shard.empty()) o.shard = Shard::parse(a->shard, "--shard");
            o.progress = !a->quiet;
            o.plots = !a->no_plots;
            o.peak_bound = !a->no_peak_bound;
            if (!a->de_objective.empty()) o.de_objective = fit::parse_precision(a->de_objective, "--de-objective");
            o.fit_seed = uint64_t(a->seed);
            std::stringstream ms(a->methods);
            for (std::string m; std::getline(ms, m, ',');)
              if (!m.empty()) o.methods.push_back(eval::MethodSpec::parse(m));
            a->slurm.check_given();
            if (a->slurm.shards > 0) {
              o.validate("run options");  // refused here, not in the first job
              return a->slurm.run(g, o.out_dir, o.until, a->shard, eval::estimate_task_memory_mb(eval::pipeline_rig(o)));
            }
            const auto r = eval::run_pipeline(o);
            if (o.until != "report") {
              print_stages_done("run", o.until, o.shard, o.out_dir);
              return 0;
            }
            std::printf("%s\nreport: %s\n", eval::summary_table(r.report).c_str(), r.report_md_path.c_str());
            return 0;
          }};
}

Command add_sweep(CLI::App& app, const Globals& g) {
  struct Args {
    std::string config;
    eval::SweepOptions o;
    SlurmArgs slurm;
    std::string shard;
    bool quiet = false, no_plots = false;
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = app.add_subcommand("sweep", "run a study grid (noise, normal error, cameras, texel density, methods, budget, seed)");
  c->add_option("config", a->config, "sweep file (docs/pipeline.md)")->required()->check(CLI::ExistingFile);
  c->add_option("--out", a->o.out_dir, "output folder (sweep.csv, sweep.json, plots/, shared stages)")->required();
  c->add_flag("--no-plots", a->no_plots, "skip the matplotlib plots");
  add_stage_options(c, a->o.until, a->shard);
  a->slurm.add_to(c);
  c->add_flag("--quiet", a->quiet, "no progress lines");
  return {c, [a, &g] {
            a->o.progress = !a->quiet;
            a->o.plots = !a->no_plots;
            a->slurm.check_given();
            if (a->slurm.shards > 0)
              return a->slurm.run(g, a->o.out_dir, a->o.until, a->shard, eval::sweep_task_memory_mb(a->config));
            if (!a->shard.empty()) a->o.shard = Shard::parse(a->shard, "--shard");
            const auto r = eval::run_sweep(a->config, a->o);
            if (a->o.until != "report") {
              print_stages_done("sweep (every point)", a->o.until, a->o.shard, a->o.out_dir);
              return 0;
            }
            std::printf("sweep: %zu rows -> %s/sweep.csv, sweep.json\n", r["rows"].size(), a->o.out_dir.c_str());
            return 0;
          }};
}

}  // namespace cider::cli
