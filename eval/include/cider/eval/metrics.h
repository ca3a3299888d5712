#pragma once
// The evaluation stage's scores (docs/evaluation.md).
//
// One image convention for every PSNR in the project:
//   tone(L) = clamp(L / L_peak, 0, 1) per channel, L linear radiance (W m^-2 sr^-1), with
//   L_peak = (I_max / (pi r^2)) / white_level, so that an ideal white diffuser facing the
//   brightest lamp at the lamp-arc radius r reads white_level (default 0.5: one stop of
//   headroom above white; brighter highlights clip, as in an 8-bit camera's exposure).
//   PSNR = 10 log10(1 / MSE), the MSE taken over the RGB values of the scored pixels
//   (object pixels whose texel was fitted), pooled over every image of a split.
#include <cstdint>
#include <nlohmann/json.hpp>
#include <vector>

#include "cider/frame.h"

namespace cider::eval {

struct ToneConvention {
  double peak_radiance = 1.0;  // L_peak
  double white_level = 0.5;
  double tone(double radiance) const {
    double v = radiance / peak_radiance;
    return v < 0 ? 0 : v > 1 ? 1 : v;
  }
  static ToneConvention for_rig(double max_lamp_intensity, double lamp_arc_radius, double white_level = 0.5);
  nlohmann::json to_json() const;
};

// PSNR of an MSE on [0, 1] values: +inf for 0, NaN when nothing was compared (mse NaN).
double psnr_db(double mse);

// Errors of rendered against captured values: tone-mapped (for PSNR) and linear (relative
// RMSE, unclipped, which sees highlight errors the clipped PSNR cannot).
struct ImageError {
  double sse = 0;                   // sum of (tone(rendered) - tone(captured))^2
  double lin_sse = 0, lin_ref = 0;  // sum of (rendered - captured)^2 and of captured^2
  uint64_t values = 0;              // channel values compared
  void add(double rendered, double captured, const ToneConvention& t) {
    double d = t.tone(rendered) - t.tone(captured), dl = rendered - captured;
    sse += d * d;
    lin_sse += dl * dl;
    lin_ref += captured * captured;
    ++values;
  }
  ImageError& operator+=(const ImageError& o);
  double mse() const;
  double psnr_db() const { return eval::psnr_db(mse()); }
  double relative_rmse_linear() const;
};

// Summary of a per-texel error: mean, median, 90th percentile and maximum. Percentiles
// interpolate linearly between order statistics (q (n - 1) from the smallest). NaN entries
// are a caller's bug and throw.
struct Distribution {
  size_t count = 0;
  double mean = 0, median = 0, p90 = 0, max = 0;
  static Distribution of(std::vector<double> values);
  nlohmann::json to_json() const;
};
double percentile(const std::vector<double>& sorted, double q);

// Angle between two directions in degrees, accurate for tiny angles (atan2 of |a x b|, a.b).
double angle_deg(const Vec3& a, const Vec3& b);

}  // namespace cider::eval
