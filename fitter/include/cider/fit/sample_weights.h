#pragma once
// Sample weights from each sample's uncertainty (docs/fitting.md, "Sample weights"): the
// least-squares weight of sample j is 1 / (sigma_j^2 + sigma_0j^2), sigma_j from the samples
// file (TexelData::sigma: what the resampler saw in the pixels around the sample) and sigma_0j
// = relative x level_j for what it cannot see (interreflection, calibration, texture), level_j
// = the sample's mean |I| over the channels + 0.1 x the texel's median level (so that no
// weight is unbounded).
#include <string>
#include <vector>

#include "cider/fit/texel.h"

namespace cider::fit {

enum class SampleWeighting { None, Sigma };
std::string to_string(SampleWeighting w);
// "none" or "sigma"; throws cider::Error(source, ...) quoting the text otherwise.
SampleWeighting parse_sample_weighting(const std::string& text, const std::string& source);

struct SampleWeightSettings {
  SampleWeighting mode = SampleWeighting::None;
  double relative = 0.1;  // sigma_0j / level_j
  void validate(const std::string& source) const;
};

// Each sample's level: its mean |I| over the channels plus 0.1 x the texel's median of those
// (at least 0.01 x their mean): the scale model selection's held-out losses are relative to.
std::vector<double> sample_levels(const TexelData& t);

// The observations as the weighted objective sees them: s_j I_c(j) for c = r, g, b, one
// channel after another (3 x t.size() values); t.weight must hold a weight per sample.
std::vector<double> weighted_observations(const TexelData& t);

// Sets t.weight (the square root of each sample's weight, normalised to a mean square of 1, so
// that the objective keeps the scale of the unweighted one) from t.sigma; clears it for mode
// None. Throws cider::Error(source, ...) when the mode needs sigmas the texel does not have
// (a samples file of version 1 or 2).
void set_sample_weights(TexelData& t, const SampleWeightSettings& s, const std::string& source);

}  // namespace cider::fit
