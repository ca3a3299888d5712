#include "cider/eval/metrics.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>

namespace cider::eval {

ToneConvention ToneConvention::for_rig(double max_lamp_intensity, double lamp_arc_radius, double white_level) {
  ToneConvention t;
  t.white_level = white_level;
  t.peak_radiance = max_lamp_intensity / (std::numbers::pi * lamp_arc_radius * lamp_arc_radius) / white_level;
  return t;
}

nlohmann::json ToneConvention::to_json() const {
  return {{"tone", "clamp(L / peak_radiance, 0, 1) per channel, L linear radiance"},
          {"peak_radiance_W_m2_sr", peak_radiance},
          {"white_level", white_level},
          {"white_level_means", "an ideal white diffuser facing the brightest lamp at the lamp-arc radius reads this"},
          {"psnr", "10 log10(1 / MSE) over the RGB values of scored pixels (object pixels whose texel was fitted), pooled over a split"}};
}

double psnr_db(double mse) {
  if (std::isnan(mse)) return std::numeric_limits<double>::quiet_NaN();
  if (mse <= 0) return std::numeric_limits<double>::infinity();
  return -10.0 * std::log10(mse);
}

ImageError& ImageError::operator+=(const ImageError& o) {
  sse += o.sse;
  lin_sse += o.lin_sse;
  lin_ref += o.lin_ref;
  values += o.values;
  return *this;
}

double ImageError::mse() const { return values ? sse / double(values) : std::numeric_limits<double>::quiet_NaN(); }

double ImageError::relative_rmse_linear() const {
  if (!values) return std::numeric_limits<double>::quiet_NaN();
  return lin_ref > 0 ? std::sqrt(lin_sse / lin_ref) : std::sqrt(lin_sse / double(values));
}

double percentile(const std::vector<double>& s, double q) {
  if (s.empty()) return std::numeric_limits<double>::quiet_NaN();
  double pos = q * double(s.size() - 1);
  size_t i = size_t(std::floor(pos));
  if (i + 1 >= s.size()) return s.back();
  double f = pos - double(i);
  return s[i] + f * (s[i + 1] - s[i]);
}

Distribution Distribution::of(std::vector<double> v) {
  Distribution d;
  d.count = v.size();
  if (v.empty()) {
    d.mean = d.median = d.p90 = d.max = std::numeric_limits<double>::quiet_NaN();
    return d;
  }
  for (double x : v)
    if (std::isnan(x)) throw std::invalid_argument("Distribution::of: NaN value");
  std::sort(v.begin(), v.end());
  double sum = 0;
  for (double x : v) sum += x;
  d.mean = sum / double(v.size());
  d.median = percentile(v, 0.5);
  d.p90 = percentile(v, 0.9);
  d.max = v.back();
  return d;
}

nlohmann::json Distribution::to_json() const {
  return {{"count", count}, {"mean", mean}, {"median", median}, {"p90", p90}, {"max", max}};
}

double angle_deg(const Vec3& a, const Vec3& b) {
  return std::atan2(glm::length(glm::cross(a, b)), glm::dot(a, b)) * 180.0 / std::numbers::pi;
}

}  // namespace cider::eval
