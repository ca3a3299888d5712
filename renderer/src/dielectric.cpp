#include "cider/dielectric.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace cider {
namespace {
constexpr double kPi = std::numbers::pi;

double sqr(double x) { return x * x; }

// Refraction of w (pointing away from the surface) through a facet of normal n; false on
// total internal reflection. etap receives the relative index across the crossing.
bool refract(const Vec3& w, Vec3 n, double eta, double& etap, Vec3& wt) {
  double cos_i = glm::dot(n, w);
  if (cos_i < 0) {
    eta = 1 / eta;
    cos_i = -cos_i;
    n = -n;
  }
  const double sin2_i = std::max(0.0, 1 - cos_i * cos_i), sin2_t = sin2_i / (eta * eta);
  if (sin2_t >= 1) return false;
  const double cos_t = std::sqrt(std::max(0.0, 1 - sin2_t));
  wt = -w / eta + (cos_i / eta - cos_t) * n;
  etap = eta;
  return true;
}

// Generalised half vector of (wo, wi), facing +z, and the relative index; false when the
// configuration has no microfacet (grazing, or a back-facing facet).
bool half_vector(const Vec3& wo, const Vec3& wi, double eta, Vec3& wm, double& etap) {
  const double co = wo.z, ci = wi.z;
  if (co == 0 || ci == 0) return false;
  const bool reflect = co * ci > 0;
  etap = reflect ? 1.0 : (co > 0 ? eta : 1 / eta);
  wm = wi * etap + wo;
  const double len2 = glm::dot(wm, wm);
  if (!(len2 > 0)) return false;
  wm /= std::sqrt(len2);
  if (wm.z < 0) wm = -wm;
  return !(glm::dot(wm, wi) * ci < 0 || glm::dot(wm, wo) * co < 0);
}
}  // namespace

double fresnel_dielectric(double cos_i, double eta) {
  cos_i = std::clamp(cos_i, -1.0, 1.0);
  if (cos_i < 0) {
    eta = 1 / eta;
    cos_i = -cos_i;
  }
  const double sin2_t = (1 - cos_i * cos_i) / (eta * eta);
  if (sin2_t >= 1) return 1.0;
  const double cos_t = std::sqrt(std::max(0.0, 1 - sin2_t));
  const double r_parl = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
  const double r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
  return (r_parl * r_parl + r_perp * r_perp) / 2;
}

double RoughDielectric::eval(const Vec3& wo, const Vec3& wi) const {
  if (smooth() || eta_ == 1) return 0.0;
  Vec3 wm;
  double etap;
  if (!half_vector(wo, wi, eta_, wm, etap)) return 0.0;
  const double F = fresnel_dielectric(glm::dot(wo, wm), eta_);
  if (wo.z * wi.z > 0) return D(wm) * G(wo, wi) * F / std::abs(4 * wi.z * wo.z);
  const double denom = sqr(glm::dot(wi, wm) + glm::dot(wo, wm) / etap) * wi.z * wo.z;
  const double ft = D(wm) * (1 - F) * G(wo, wi) * std::abs(glm::dot(wi, wm) * glm::dot(wo, wm) / denom);
  return ft / (etap * etap);
}

double RoughDielectric::pdf(const Vec3& wo, const Vec3& wi) const {
  if (smooth() || eta_ == 1) return 0.0;
  Vec3 wm;
  double etap;
  if (!half_vector(wo, wi, eta_, wm, etap)) return 0.0;
  const double R = fresnel_dielectric(glm::dot(wo, wm), eta_), T = 1 - R;
  if (wo.z * wi.z > 0) return visible_pdf(wo, wm) / (4 * std::abs(glm::dot(wo, wm))) * R / (R + T);
  const double denom = sqr(glm::dot(wi, wm) + glm::dot(wo, wm) / etap);
  return visible_pdf(wo, wm) * std::abs(glm::dot(wi, wm)) / denom * T / (R + T);
}

double RoughDielectric::Sample::weight() const { return pdf > 0 ? f * std::abs(wi.z) / pdf : 0.0; }

std::optional<RoughDielectric::Sample> RoughDielectric::sample(const Vec3& wo, double uc, double u1,
                                                               double u2) const {
  if (wo.z == 0) return std::nullopt;
  Sample s;
  if (eta_ == 1) {  // index-matched: no interface at all
    s.wi = -wo;
    s.pdf = 1;
    s.f = 1 / std::abs(s.wi.z);
    return s;
  }
  if (smooth()) {
    const double R = fresnel_dielectric(wo.z, eta_), T = 1 - R;
    if (uc < R / (R + T)) {
      s.wi = {-wo.x, -wo.y, wo.z};
      s.f = R / std::abs(s.wi.z);
      s.pdf = R / (R + T);
      s.reflected = true;
      return s;
    }
    double etap;
    if (!refract(wo, Vec3(0, 0, 1), eta_, etap, s.wi)) return std::nullopt;
    s.f = T / std::abs(s.wi.z) / (etap * etap);
    s.pdf = T / (R + T);
    return s;
  }
  const Vec3 wm = sample_visible_normal(wo, u1, u2);
  const double R = fresnel_dielectric(glm::dot(wo, wm), eta_), T = 1 - R;
  if (uc < R / (R + T)) {
    s.wi = glm::reflect(-wo, wm);
    if (!(wo.z * s.wi.z > 0)) return std::nullopt;
    s.pdf = visible_pdf(wo, wm) / (4 * std::abs(glm::dot(wo, wm))) * R / (R + T);
    s.f = D(wm) * G(wo, s.wi) * R / std::abs(4 * s.wi.z * wo.z);
    s.reflected = true;
  } else {
    double etap;
    if (!refract(wo, wm, eta_, etap, s.wi) || wo.z * s.wi.z > 0 || s.wi.z == 0) return std::nullopt;
    const double denom = sqr(glm::dot(s.wi, wm) + glm::dot(wo, wm) / etap);
    s.pdf = visible_pdf(wo, wm) * std::abs(glm::dot(s.wi, wm)) / denom * T / (R + T);
    s.f = T * D(wm) * G(wo, s.wi) *
          std::abs(glm::dot(s.wi, wm) * glm::dot(wo, wm) / (s.wi.z * wo.z * denom)) / (etap * etap);
  }
  if (!(s.pdf > 0) || !std::isfinite(s.f)) return std::nullopt;
  return s;
}

double RoughDielectric::transmission_pdf(const Vec3& wo, const Vec3& wi) const {
  if (smooth() || eta_ == 1 || !(wo.z * wi.z < 0)) return 0.0;
  Vec3 wm;
  double etap;
  if (!half_vector(wo, wi, eta_, wm, etap)) return 0.0;
  const double denom = sqr(glm::dot(wi, wm) + glm::dot(wo, wm) / etap);
  return visible_pdf(wo, wm) * std::abs(glm::dot(wi, wm)) / denom;
}

std::optional<RoughDielectric::Sample> RoughDielectric::sample_transmission(const Vec3& wo, double u1,
                                                                            double u2) const {
  if (wo.z == 0) return std::nullopt;
  Sample s;
  double etap;
  if (eta_ == 1) {
    s.wi = -wo;
    s.pdf = 1;
    s.f = 1 / std::abs(s.wi.z);
    return s;
  }
  if (smooth()) {
    if (!refract(wo, Vec3(0, 0, 1), eta_, etap, s.wi)) return std::nullopt;
    s.pdf = 1;
    s.f = (1 - fresnel_dielectric(wo.z, eta_)) / std::abs(s.wi.z) / (etap * etap);
    return s;
  }
  const Vec3 wm = sample_visible_normal(wo, u1, u2);
  if (!refract(wo, wm, eta_, etap, s.wi) || wo.z * s.wi.z >= 0) return std::nullopt;
  const double T = 1 - fresnel_dielectric(glm::dot(wo, wm), eta_);
  const double denom = sqr(glm::dot(s.wi, wm) + glm::dot(wo, wm) / etap);
  s.pdf = visible_pdf(wo, wm) * std::abs(glm::dot(s.wi, wm)) / denom;
  s.f = T * D(wm) * G(wo, s.wi) * std::abs(glm::dot(s.wi, wm) * glm::dot(wo, wm) / (s.wi.z * wo.z * denom)) /
        (etap * etap);
  if (!(s.pdf > 0) || !std::isfinite(s.f)) return std::nullopt;
  return s;
}

}  // namespace cider
