#include "cider/microfacet.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "cider/error.h"
#include "cider/trowbridge_reitz.h"

namespace cider {
namespace {
constexpr double kPi = std::numbers::pi;
double mean(const Vec3& v) { return (v.x + v.y + v.z) / 3.0; }
}  // namespace

Microfacet Microfacet::from_metallic_roughness(const Vec3& base_color, double metallic, double roughness) {
  Microfacet m;
  m.rho_d = base_color * (1.0 - metallic);
  m.f0 = Vec3(0.04 * (1.0 - metallic)) + base_color * metallic;
  m.alpha = roughness * roughness;
  return m;
}

Vec3 Microfacet::fresnel(double c) const {
  const double x = std::clamp(1.0 - c, 0.0, 1.0);
  const double x2 = x * x;
  return f0 + (Vec3(1.0) - f0) * (x2 * x2 * x);
}

Vec3 Microfacet::eval(const Vec3& wi, const Vec3& wo) const {
  if (!(wi.z > 0) || !(wo.z > 0)) return Vec3(0.0);
  Vec3 wm = wi + wo;
  const double len2 = glm::dot(wm, wm);
  if (!(len2 > 0)) return rho_d / kPi;
  wm /= std::sqrt(len2);
  const TrowbridgeReitz tr(alpha);
  const double s = tr.D(wm) * tr.G(wo, wi) / (4.0 * wi.z * wo.z);
  return rho_d / kPi + fresnel(glm::dot(wo, wm)) * s;
}

double Microfacet::specular_probability(const Vec3& wo) const {
  const double d = std::max(0.0, mean(rho_d)), s = std::max(0.0, mean(fresnel(wo.z)));
  return d + s > 0 ? s / (d + s) : 0.0;
}

double Microfacet::pdf(const Vec3& wo, const Vec3& wi) const {
  if (!(wo.z > 0) || !(wi.z > 0)) return 0.0;
  const double ps = specular_probability(wo);
  double p = (1.0 - ps) * wi.z / kPi;
  Vec3 wm = wi + wo;
  const double len2 = glm::dot(wm, wm);
  if (ps > 0 && len2 > 0) {
    wm /= std::sqrt(len2);
    // Reflection maps the visible normal's density to wi's with the Jacobian 1 / (4 |wo . wm|).
    p += ps * TrowbridgeReitz(alpha).visible_pdf(wo, wm) / (4.0 * std::abs(glm::dot(wo, wm)));
  }
  return p;
}

std::optional<BrdfSample> Microfacet::sample(const Vec3& wo, double u_select, double u1, double u2) const {
  if (!(wo.z > 0)) return std::nullopt;
  Vec3 wi;
  if (u_select < specular_probability(wo)) {
    const Vec3 wm = TrowbridgeReitz(alpha).sample_visible_normal(wo, u1, u2);
    wi = 2.0 * glm::dot(wo, wm) * wm - wo;
  } else {
    const double sin_t = std::sqrt(u1), cos_t = std::sqrt(1.0 - u1), phi = 2.0 * kPi * u2;
    wi = {sin_t * std::cos(phi), sin_t * std::sin(phi), cos_t};
  }
  if (!(wi.z > 0)) return std::nullopt;
  const double p = pdf(wo, wi);
  if (!(p > 0) || !std::isfinite(p)) return std::nullopt;
  return BrdfSample{wi, eval(wi, wo), p};
}

void Microfacet::validate(const std::string& source) const {
  for (int c = 0; c < 3; ++c) {
    if (!(rho_d[c] >= 0.0 && rho_d[c] <= 1.0))
      throw Error(source, "diffuse albedo rho_d[" + std::to_string(c) + "] = " + fmt(rho_d[c]) + " is outside [0, 1]");
    if (!(f0[c] >= 0.0 && f0[c] <= 1.0))
      throw Error(source, "Fresnel reflectance F0[" + std::to_string(c) + "] = " + fmt(f0[c]) + " is outside [0, 1]");
  }
  if (!(alpha >= kMinAlpha && alpha <= 1.0))
    throw Error(source, "GGX alpha = " + fmt(alpha) + " is outside [" + fmt(kMinAlpha) +
                            ", 1] (glTF roughness r gives alpha = r^2)");
}

}  // namespace cider
