#pragma once
// Image-space refinement (`+refine`, `cider refine`): fit what each pixel measures.
//
// A sample is the resampler's bilinear read of the 2 x 2 pixels around the texel's projected
// centre, divided by the lamp's irradiance at the centre (docs/samples-format.md). Each pixel
// is the mean radiance over its one-pixel box, so once a texel is smaller than that
// footprint a sample mixes its neighbours' normals and BRDFs, and a fit that reads it as a
// point value at one texel (the per-texel fit) cannot undo the mix. The forward model here is
// the read itself: the same bilinear weights over the same pixels, each pixel the mean over
// q x q points of its one-pixel box (the grid's centres: `quadrature`, default 2) of the
// radiance the fitted texel maps give there, shaded as `cider eval` shades them (TexelMap:
// bilinear blend of the texels' BRDF values, their normals blended in the mesh frame), under
// the capture's known point lamp. Quadrature 0 casts the capture's own camera rays instead (the
// renderer's jittered positions, from the render seed): an oracle for studies, since no real
// camera reports them. Geometry and occlusion of the camera rays come
// from the mesh and the cameras the samples were read with (estimated or true); the truth
// layers and the scene's normal map are never read. Held-out captures are not in the samples.
//
// The objective is what the score sees, over the pixels the samples read: the sum over those
// (capture, pixel) pairs and channels of (tone(measured) - tone(model))^2, both radiance, tone
// the evaluation's convention at white level 0.5 (clipped at its peak: docs/evaluation.md).
// It is lowered from the per-texel fit by sweeps over a colouring of the texels in which no
// two texels of one colour shade a pixel in common. For each colour, every texel of it is
// refitted by LM (its own model: lobes, normal; a lobe its samples do not see held), without
// the samples of every check_views-th view:
//   - relaxed sweeps (`iterations`): a fixed point through the per-texel model (a Van Cittert
//     iteration), to the targets P + beta (measured - R), P its point value (what the
//     per-texel fit predicts), R the model's read under the current maps, weighted by the
//     irradiance (radiance residuals) and by 0.01 where the measurement is above the tone's
//     peak;
//   - then pixel sweeps (`pixel_sweeps`): on its own block of the objective (the tone
//     residuals of the training measurements it changes, every other texel held), the BRDF's
//     Jacobian columns analytic, the normal's by forward differences.
// A texel keeps its step only if the measurements it changes (its alone in its colour) fit
// better and their check views' part no worse.
// Then joint steps (`joint_iterations`): Levenberg-Marquardt over every texel at once on the
// training measurements, the texels' block Jacobians (as the pixel sweeps make them) its
// columns, the damped normal equations solved by conjugate gradients preconditioned by the
// blocks; each texel keeps its part of the step by the same rule (judged with its neighbours
// moved), and the step is taken only if the whole objective falls and its check views' part
// does not rise. So every kept step lowers the objective, and the result's is never above the
// start's. Texels are refitted in parallel and every sum runs in a fixed order: the result
// does not depend on the thread count.
//
// Not modelled: shadows inside a read's footprint (the resampler drops samples whose
// footprint corners are shadowed), interreflection (the rig renders direct light), sensor
// noise (it is in the measurement, not the model).
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cider/fit/surface.h"

namespace cider::eval {

struct RefineOptions {
  bool force = false;    // replace a fit folder of other samples or settings
  bool progress = true;  // one line per iteration on stderr
  // A study option: a fit folder of the same texels (e.g. the budget's perfect-samples fit)
  // whose parameters start the refinement where its texel has the same model; its config_hash
  // goes into settings.refine.start_from, so the result is told apart from a plain refinement.
  std::string start_from;
};

struct RefineSummary {
  size_t texels = 0, samples = 0, pixels = 0, points = 0;  // refined texels, samples used, pixels and points modelled
  std::vector<double> objective;  // after each iteration, [0] the per-texel fit's
  std::vector<bool> accepted;     // per iteration (from 1): whether its maps were kept
  double seconds = 0;
  std::string stopped;  // why the iterations ended
};

// Refines the finished fit in base_fit_dir (of the samples file samples_path, read from
// capture_dir) into out_dir, a fit folder (fit.json with `settings.refine` and the refinement's
// record, texels.csv) that cider eval reads like any other. `settings` are the base fit's with
// refine set; a base of other settings or other samples is an error naming it.
RefineSummary refine_fit(const std::string& capture_dir, const std::string& samples_path, const std::string& base_fit_dir,
                         const std::string& out_dir, const fit::FitSettings& settings, const RefineOptions& o);

// The refinement's objective of a fit (its texels' parameters) on the samples: what
// refine_fit lowers, and the part of it on the check views (every check_views-th view; 0:
// none), for tests and studies.
struct RefineObjective {
  double total = 0, check = 0;
};
RefineObjective refine_objective(const std::string& capture_dir, const std::string& samples_path, const std::string& fit_dir,
                                 int quadrature, int check_views = 0);

// Every sample's read as the refinement models it under the fit in fit_dir (the samples of
// fitted texels and training captures): its texel index and capture, the measured value and
// the model's read, reflectance (1/sr).
struct SampleRead {
  uint32_t texel = 0, capture = 0;
  double measured[3] = {0, 0, 0}, model[3] = {0, 0, 0};
};
std::vector<SampleRead> sample_reads(const std::string& capture_dir, const std::string& samples_path,
                                     const std::string& fit_dir, int quadrature);

// The pixel sweeps' analytic Jacobian (BRDF columns) of the first `texels` fitted texels'
// blocks under the fit in fit_dir, against central differences of the same residuals: per
// texel, its free BRDF columns, the largest |analytic - numeric| entry and the largest
// |numeric| entry (for tests).
struct BlockJacobianCheck {
  uint32_t texel = 0;
  int free_columns = 0;
  double max_error = 0, max_entry = 0;
};
std::vector<BlockJacobianCheck> check_block_jacobians(const std::string& capture_dir, const std::string& samples_path,
                                                      const std::string& fit_dir, const fit::FitSettings& settings,
                                                      size_t texels);

// The joint step's Jacobian (every texel's block joined) under the fit in fit_dir: J v for a
// random direction v against central differences of the whole model's training residuals
// along v (relative RMS difference over the rows), and J's transpose against it
// (|<y, J v> - <J^T y, v>| relative, y random), for tests.
struct JointJacobianCheck {
  size_t unknowns = 0, rows = 0;
  double relative_error = 0, adjoint_error = 0;
};
JointJacobianCheck check_joint_jacobian(const std::string& capture_dir, const std::string& samples_path,
                                        const std::string& fit_dir, const fit::FitSettings& settings);

}  // namespace cider::eval
