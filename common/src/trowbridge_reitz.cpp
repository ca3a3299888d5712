#include "cider/trowbridge_reitz.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace cider {
namespace {
constexpr double kPi = std::numbers::pi;
double sqr(double x) { return x * x; }
}  // namespace

double TrowbridgeReitz::D(const Vec3& wm) const {
  const double cos2 = wm.z * wm.z;
  const double cos4 = cos2 * cos2;
  if (cos4 < 1e-16) return 0.0;
  const double tan2 = std::max(0.0, 1 - cos2) / cos2;
  const double e = tan2 / (alpha_ * alpha_);
  return 1.0 / (kPi * alpha_ * alpha_ * cos4 * sqr(1 + e));
}

double TrowbridgeReitz::lambda(const Vec3& w) const {
  const double cos2 = w.z * w.z;
  if (cos2 <= 0) return 0.0;  // pbrt: an infinite tangent gives 0
  const double tan2 = std::max(0.0, 1 - cos2) / cos2;
  return (std::sqrt(1 + alpha_ * alpha_ * tan2) - 1) / 2;
}

double TrowbridgeReitz::visible_pdf(const Vec3& w, const Vec3& wm) const {
  const double c = std::abs(w.z);
  if (c == 0) return 0.0;
  return G1(w) / c * D(wm) * std::abs(glm::dot(w, wm));
}

Vec3 TrowbridgeReitz::sample_visible_normal(const Vec3& w, double u1, double u2) const {
  // Heitz 2018: stretch, sample the projected hemisphere, unstretch.
  Vec3 wh = glm::normalize(Vec3(alpha_ * w.x, alpha_ * w.y, w.z));
  if (wh.z < 0) wh = -wh;
  const Vec3 t1 = wh.z < 0.99999 ? glm::normalize(glm::cross(Vec3(0, 0, 1), wh)) : Vec3(1, 0, 0);
  const Vec3 t2 = glm::cross(wh, t1);
  const double r = std::sqrt(u1), phi = 2 * kPi * u2;
  double px = r * std::cos(phi), py = r * std::sin(phi);
  const double h = std::sqrt(std::max(0.0, 1 - px * px));
  const double s = (1 + wh.z) / 2;
  py = (1 - s) * h + s * py;
  const double pz = std::sqrt(std::max(0.0, 1 - px * px - py * py));
  const Vec3 nh = px * t1 + py * t2 + pz * wh;
  return glm::normalize(Vec3(alpha_ * nh.x, alpha_ * nh.y, std::max(1e-6, nh.z)));
}

}  // namespace cider
