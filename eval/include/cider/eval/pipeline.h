#pragma once
// The whole pipeline, `cider run SCENE`: render -> calibrate -> resample -> fit (one per
// method) -> eval (one per method) -> report, into one folder (docs/pipeline.md):
//
//   OUT/capture/          cider render (and the calibration session; calibrate writes
//                         capture/calibration/cameras_estimated.json)
//   OUT/samples.bin       cider resample
//   OUT/fit-NAME/         cider fit, one per method
//   OUT/eval-NAME/        cider eval, one per method
//   OUT/samples-true-cameras.bin, OUT/samples-perfect.bin, OUT/budget/fit-NAME-{true-cameras,
//                         perfect-samples}/   with --budget: the rungs' samples and fits
//   OUT/report.{json,md}, OUT/plots/
//   OUT/pipeline.json     each stage's input hash, time and state
//
// A stage is skipped when pipeline.json records it finished with the same input hash (its
// settings and the hashes of the stages it reads), so re-running a finished folder does no
// work; a stage whose inputs changed is redone and so is everything after it. Interrupted
// renders and fits resume where they stopped (their own resume logic).
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "cider/eval/evaluate.h"
#include "cider/fit/surface.h"
#include "cider/resample.h"
#include "cider/rig.h"
#include "cider/shard.h"

namespace cider::eval {

// A method of the comparison, written method[:preset][+normals|+auto][+share][+refine][@family], e.g. "lm",
// "jde", "cider:fast", "cider+normals", "cider:fast+auto", "lm:fast@microfacet". The lobe count
// is the preset's (paper presets: LM 1 lobe, jDE and CIDER 2; the microfacet family has one
// specular lobe); +auto chooses per texel up to it, and whether to estimate the normal.
struct MethodSpec {
  std::string name;  // as written (also the folder suffix, with ':' and '+' kept readable)
  fit::Method method = fit::Method::CIDER;
  std::string preset;  // empty: the pipeline's default preset
  bool normals = false;
  bool select = false;  // +auto: model selection per texel (normals is then true)
  bool share = false;   // +share: shared lobes after the per-texel fits
  bool refine = false;  // +refine: image-space refinement of the per-texel fits (refine.h)
  Family family = Family::Lafortune;
  static MethodSpec parse(const std::string& text);
  // The method a +refine method refines (its name without +refine); *this otherwise.
  MethodSpec base() const;
  std::string folder() const;  // "fit-" / "eval-" suffix
};

struct PipelineOptions {
  std::string scene, rig, out_dir;  // rig: empty = the bundled scenes/rig_default.json
  // A rig variant (cider sweep's rig axis): a JSON merge patch on the rig file, checked as the
  // file is; null: the file as it is. rig_variant names it in messages.
  nlohmann::json rig_patch;
  std::string rig_variant;
  std::vector<MethodSpec> methods;
  std::string default_preset = "paper-ceramic";
  std::string cameras = "estimated";  // true | estimated (from the calibration session)
  int atlas = 48;                     // texels per UV unit
  double patch_texel_m = 0;           // surface patch size of meshes without UVs (0: two pixel footprints)
  int max_samples = 0;                // at most this many samples per texel (0 = all; ResampleOptions)
  double normal_noise_deg = 0;        // resampler normal error (study axis)
  double camera_error_deg = 0, camera_error_mm = 0;  // resampler camera pose error (study axis)
  double noise_gain = 0;              // > 0: sensor noise on, with this gain (e-/unit radiance)
  int ldr_bits = 0;                   // 8 or 12: the rig's LDR sensor on (brackets, calibrated), 0 = as the rig says
  uint64_t noise_seed = 7;
  // Overrides; unset: the rig's or the presets' value. Each is checked as the same field of a
  // rig file or fit.json is (validate).
  std::optional<int> spp;              // the rig's camera samples per pixel
  std::optional<int> min_samples;      // the fit presets' 20
  std::optional<fit::Precision> de_objective;  // DE's selection (fit::FitSettings)
  std::optional<int> max_generations;  // the DE presets' budget
  bool peak_bound = true;              // plausible lobes (fit::ModelSpec::peak_bound)
  std::optional<int> tile_texels;      // the texels per fit tile (64)
  uint64_t fit_seed = 1;
  double white_level = 0.5;
  // The error budget (docs/evaluation.md): every method also fitted to samples resampled with
  // the true cameras (when the pipeline's are not) and to perfect samples, and every eval
  // scores the five rungs.
  bool budget = false;
  std::string texel_filter = "bilinear";  // re-render lookup: bilinear | nearest (texel_map.h)
  bool plots = true;
  bool progress = true;
  // Shared stages (cider sweep): where the capture and the samples live and which state
  // file records the stages. Empty: OUT/capture, OUT/samples.bin, OUT/pipeline.json.
  std::string capture_dir, samples_path, state_file;
  // The last stage to run (the others wait for a later run): "render", "resample" (with the
  // calibration and the budget's samples), "fit", "eval" or "report" (all).
  std::string until = "report";
  // One of N processes running stage `until` together (render: views; fit: tiles; eval: views):
  // every stage before it must be finished (a run with the stage before as `until`), and the
  // shard records nothing in the state file; a later run without a shard merges (docs/pipeline.md).
  Shard shard;

  // Checks every option before any stage runs (an hour of rendering must not end in a
  // refused value): the rig with its overrides, the resampling and every method's fit
  // settings, through the same checks as their files; throws cider::Error(source, ...).
  void validate(const std::string& source) const;
};

struct StageRun {
  std::string stage;
  bool ran = false;
  double seconds = 0;
  std::string note;
};

struct PipelineResult {
  std::vector<StageRun> stages;
  // What the capture cost: its images and the render stage's seconds when it ran (a shared
  // capture's first run, from the state file).
  size_t captures = 0;
  double render_seconds = 0;
  nlohmann::json report;
  std::string report_md_path;
};

PipelineResult run_pipeline(const PipelineOptions& o);

// The budget rungs of one finished fit, made (or reused) in BUDGET_DIR for `cider eval
// --budget`: the fit's samples resampled again with the true cameras (the options come from
// the samples header; skipped when they were the true cameras already), their perfect
// samples, and the fit's settings fitted to each. Finished fits are reused (fit resume).
BudgetFits prepare_budget(const std::string& capture_dir, const std::string& samples_path, const std::string& fit_dir,
                          const std::string& budget_dir, bool progress);

// The rig a pipeline renders with: the rig file with the options' overrides (spp, sensor
// noise, LDR), checked as a rig file is.
Rig pipeline_rig(const PipelineOptions& o);
// The resampling a pipeline does.
ResampleOptions pipeline_resample_options(const PipelineOptions& o);

// The fit settings a method gets in the pipeline.
fit::FitSettings method_settings(const MethodSpec& m, const PipelineOptions& o);

}  // namespace cider::eval
