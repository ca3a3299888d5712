#pragma once
// The evaluation stage: `cider eval CAPTURE FIT` (docs/evaluation.md).
//
//  - Re-renders every capture (training and held-out) with the fitted texel maps through the
//    capture's own integrator settings, cameras, lamps and random streams, and scores it
//    against the captured image under the one tone convention (metrics.h). The same is done
//    with the true reflectance sampled at the texels: the ceiling that texel quantisation
//    alone allows, so a fit's PSNR can be read against what any fit could reach.
//  - Scores the fitted parameters against the scene's true material at every fitted texel:
//    BRDF-space RMS (fit::brdf_error), per-parameter errors, normal angular error.
//  - Collects the fit's cost: wall time, evaluations and time per texel.
// Writes OUT/eval.json, OUT/texel_errors.csv (one row per texel, for error maps) and, for a
// training and a held-out comparison image, OUT/views/*.npy (tone-mapped capture, re-render
// and scored mask) from which the report draws its false-colour figures.
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "cider/eval/metrics.h"
#include "cider/eval/texel_map.h"
#include "cider/rig.h"
#include "cider/shard.h"

namespace cider::eval {

struct EvalOptions {
  std::string out_dir;
  std::string samples;        // samples file; empty = the one fit.json names
  double white_level = 0.5;   // tone convention (metrics.h)
  bool truth_ceiling = true;  // also re-render with the true reflectance at the texels
  // How re-renders look texels up (texel_map.h): bilinear between atlas texel centres by
  // default, nearest texel as the option (docs/evaluation.md).
  TexelFilter texel_filter = TexelFilter::Bilinear;
  bool progress = true;
  // One of N processes evaluating together: only the views v with v mod N = I, recorded in
  // OUT/shards/eval_I_of_N.json (the first fit's OUT) with their comparison images; no eval.json.
  // An evaluation without a shard then merges: it takes the records of the same fits and
  // options, scores any view they lack, and writes what one process would (docs/pipeline.md).
  Shard shard;
};

// Evaluates FIT (a `cider fit` folder) against CAPTURE; returns eval.json's content.
// Throws cider::Error naming the file when an input is missing, unfinished or inconsistent
// (e.g. a fit made from other samples than the ones given).
nlohmann::json evaluate_fit(const std::string& capture_dir, const std::string& fit_dir, const EvalOptions& o);

// Several fits of one samples file at once, fit i into out_dirs[i] (EvalOptions::out_dir is
// not used): every captured image and truth layer is read once, and the truth-at-texels
// ceiling rendered once per set of fitted texels, whatever the number of fits. The results
// equal those of evaluate_fit one fit at a time (tested).
std::vector<nlohmann::json> evaluate_fits(const std::string& capture_dir, const std::vector<std::string>& fit_dirs,
                                          const std::vector<std::string>& out_dirs, const EvalOptions& o);

// The error budget's rungs that need fits of their own, for one method (docs/evaluation.md):
// the method fitted to samples resampled with the true cameras, and to perfect samples
// (cider::eval::perfect_samples). An empty true-cameras fit means the as-measured samples
// were resampled with the true cameras already (that rung is the as-measured fit).
struct BudgetFits {
  std::string true_cameras_fit, true_cameras_samples;
  std::string perfect_fit, perfect_samples;
};
struct FitToEvaluate {
  std::string fit_dir, out_dir;
  std::optional<BudgetFits> budget;  // given: eval.json gets "budget" with the five rungs
};
// The general form: fits of one samples file, each with its budget rungs if asked for.
// Renders shared between rungs: the truth maps once per set of fitted texels (and model
// class), every fit's map once whatever the number of rungs it serves.
std::vector<nlohmann::json> evaluate_fits(const std::string& capture_dir, const std::vector<FitToEvaluate>& fits,
                                          const EvalOptions& o);

// The tone convention of a capture's rig.
ToneConvention tone_for(const Rig& rig, double white_level);

// Writes a little-endian float32 .npy array (NumPy format 1.0), atomically.
void write_npy(const std::string& path, const std::vector<size_t>& shape, const std::vector<float>& data);

}  // namespace cider::eval
