#include "cider/fit/sample_weights.h"

#include <algorithm>
#include <cmath>

#include "cider/error.h"

namespace cider::fit {

std::string to_string(SampleWeighting w) { return w == SampleWeighting::Sigma ? "sigma" : "none"; }

SampleWeighting parse_sample_weighting(const std::string& text, const std::string& source) {
  if (text == "none") return SampleWeighting::None;
  if (text == "sigma") return SampleWeighting::Sigma;
  throw Error(source, "expected none or sigma, got \"" + text + "\"");
}

void SampleWeightSettings::validate(const std::string& source) const {
  if (!(std::isfinite(relative) && relative > 0))
    throw Error(source, "sample weights: relative must be a finite value > 0, got " + std::to_string(relative));
}

std::vector<double> sample_levels(const TexelData& t) {
  const size_t n = t.size();
  std::vector<double> level(n), sorted;
  for (size_t j = 0; j < n; ++j) level[j] = (std::abs(t.r[j]) + std::abs(t.g[j]) + std::abs(t.b[j])) / 3;
  sorted = level;
  if (n) std::nth_element(sorted.begin(), sorted.begin() + n / 2, sorted.end());
  double mean = 0;
  for (double l : level) mean += l;
  mean = n ? mean / double(n) : 0.0;
  // 0.1 x the median, or 0.01 x the mean where most samples are dark (a median near 0).
  const double floor = (n ? 0.1 * std::max(sorted[n / 2], 0.1 * mean) : 0.0) + 1e-12;
  for (double& l : level) l += floor;
  return level;
}

std::vector<double> weighted_observations(const TexelData& t) {
  const size_t n = t.size();
  std::vector<double> out(3 * n);
  for (size_t j = 0; j < n; ++j) {
    out[j] = t.weight[j] * t.r[j];
    out[n + j] = t.weight[j] * t.g[j];
    out[2 * n + j] = t.weight[j] * t.b[j];
  }
  return out;
}

void set_sample_weights(TexelData& t, const SampleWeightSettings& s, const std::string& source) {
  t.weight.clear();
  if (s.mode == SampleWeighting::None || t.size() == 0) return;
  if (t.sigma.size() != t.size())
    throw Error(source, "sample weights from sigma need a samples file of version 3 (with a sigma per sample); "
                        "resample the capture again, or fit with sample weights none");
  const size_t n = t.size();
  const std::vector<double> level = sample_levels(t);
  t.weight.resize(n);
  double mean = 0;
  for (size_t j = 0; j < n; ++j) {
    const double s0 = s.relative * level[j];
    t.weight[j] = 1 / (t.sigma[j] * t.sigma[j] + s0 * s0);
    mean += t.weight[j];
  }
  mean /= double(n);
  for (double& w : t.weight) w = std::sqrt(w / mean);
}

}  // namespace cider::fit
