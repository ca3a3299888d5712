#pragma once
// The error budget's oracles (docs/evaluation.md, "The error budget"): what a sample would
// read if the measurement were exact, how far the measured samples are from it, and how much
// of each true lobe a texel's samples observed.
//
// The exact value of a sample at a texel centre, with wi, wo given in the frame the samples
// use (the resampler's, mesh normal possibly perturbed) and the truth in the true shading
// frame (true normal, the used frame's tangent; the bundled lobes are isotropic):
//
//   exact = f_true(wi', wo') max(wi'.z, 0) / wi.z        (wi', wo' in the true frame)
//
// i.e. the direct radiance of a point lamp at the texel centre divided by the irradiance the
// resampler divides by (I cos(theta_i at the used normal) / d^2): the same division as a
// measured sample, and what fit::predict_sample models for a fit that co-estimates normals.
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cider/fit/samples_file.h"
#include "cider/reflectance.h"
#include "cider/scene.h"

namespace cider::eval {

// The truth at each texel of a samples file.
struct TexelTruth {
  bool has_brdf = true;           // every texel's material is a BRDF of a family (no plastic)
  std::vector<Reflectance> brdf;  // the scene's material at the texel's uv
  std::vector<Vec3> normal;     // the true shading normal (world), eval::true_normals
};
// Throws cider::Error when a texel names a surface the scene does not have.
TexelTruth texel_truth(const fit::SamplesFile& f, const Scene& scene);

// A texel's two frames: the one its samples use (the record's) and the true shading frame
// (true normal, the used frame's tangent). Built once per texel, used for all its samples.
struct TexelFrames {
  Frame used, truth;
  TexelFrames(const fit::SamplesFile& f, const TexelTruth& t, size_t texel);
  Vec3 to_true(const Vec3& local) const { return truth.to_local(used.to_world(local)); }
};

// The exact sample (formula above) of a texel with true BRDF `brdf`: wi is the incident
// direction in the used frame, wi_t and wo_t both directions in the true frame.
Vec3 exact_sample(const Reflectance& brdf, const Vec3& wi, const Vec3& wi_t, const Vec3& wo_t);

// `f` with every sample's reflectance replaced by its exact value (same directions, texels
// and captures): the perfect_samples rung's input. Refuses a scene outside the model family.
fit::SamplesFile perfect_samples(const fit::SamplesFile& f, const TexelTruth& t, const std::string& source);

// Reads SAMPLES_IN (resampled from CAPTURE), writes its perfect samples to SAMPLES_OUT.
void write_perfect_samples(const std::string& capture_dir, const std::string& samples_in, const std::string& samples_out);

// Per texel, for each true lobe in ascending n: the largest value the lobe takes over the
// texel's samples (true frame) as a fraction of its peak (Lafortune::lobe_peak; the microfacet
// family's one specular lobe: its value at normal incidence, F0 D(n) / 4, mean over
// channels). A texel is "observed" when every
// lobe reached kObservedFraction of its peak, "unobserved" when some lobe stayed below
// kUnobservedFraction, "weakly observed" otherwise.
inline constexpr double kObservedFraction = 0.5, kUnobservedFraction = 0.1;
enum class CoverageClass { Observed, Weak, Unobserved };
const char* to_string(CoverageClass c);
struct TexelCoverage {
  std::vector<double> lobe;  // ascending n
  double min_fraction = 1;   // over lobes (1 for a texel without lobes)
  CoverageClass cls = CoverageClass::Observed;
};
std::vector<TexelCoverage> coverage(const fit::SamplesFile& f, const TexelTruth& t);

// Measured samples against their exact values. A sample's relative error is
// |s - exact| / |exact| over RGB (samples whose exact value is 0 count in the squared error
// only). A highlight sample is one where the sharpest true lobe is at least half its peak.
// With sigmas (samples format 3), how well they predict the errors: the samples in bins of
// their sigma's quantile, per bin the RMS of the error of the channels' mean against the RMS
// of sigma (1 where sigma is a calibrated standard uncertainty).
struct SampleErrors {
  std::vector<double> texel_relative_rmse;  // sqrt(sum |s - exact|^2 / sum |exact|^2), NaN without samples
  nlohmann::json summary;                   // distributions, highlight share (eval.json "samples_vs_truth")
};
SampleErrors sample_errors(const fit::SamplesFile& f, const TexelTruth& t);

}  // namespace cider::eval
