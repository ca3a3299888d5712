#pragma once
// Lambert + one isotropic Trowbridge-Reitz (GGX) specular lobe with Schlick's Fresnel: the
// microfacet reflectance family (Cook-Torrance as glTF's pbrMetallicRoughness uses it, in
// pbrt-v4's conventions; single scattering, no energy compensation):
//
//   f_r(wi, wo) = rho_d / pi + F(wo . wm) D(wm) G(wo, wi) / (4 cos_i cos_o),  wm = normalize(wi + wo)
//   F(c) = F0 + (1 - F0) (1 - c)^5                                   (Schlick 1994, per channel)
//
// D and G are cider::TrowbridgeReitz (height-correlated Smith G). rho_d and F0 are per RGB
// channel, alpha the GGX roughness. Directions are local (z = the shading normal), both
// pointing away from the surface, as for cider::Lafortune.
#include <optional>
#include <string>

#include "cider/brdf_sample.h"
#include "cider/frame.h"

namespace cider {

class Microfacet {
 public:
  Vec3 rho_d{0.0};
  Vec3 f0{0.04};
  double alpha = 0.25;

  // Below this the lobe is a near-mirror that point-sampled rigs cannot see (and the
  // density overflows): refused by validate.
  static constexpr double kMinAlpha = 1e-3;

  // glTF 2.0 pbrMetallicRoughness (base colour b, metallic m, roughness r): rho_d = b (1 - m),
  // F0 = 0.04 (1 - m) + b m (a dielectric's 4% or the metal's colour), alpha = r^2.
  static Microfacet from_metallic_roughness(const Vec3& base_color, double metallic, double roughness);

  // Schlick's F per channel at c = cos(wo, wm).
  Vec3 fresnel(double c) const;
  // f_r per channel; 0 when either direction is below the horizon.
  Vec3 eval(const Vec3& wi, const Vec3& wo) const;

  // Importance sampling: cosine-weighted hemisphere sampling with probability proportional to
  // the mean diffuse albedo, else the GGX normals visible from wo (Heitz 2018) reflected, in
  // proportion to the mean Fresnel at normal incidence of wo. A reflection below the horizon
  // returns nullopt (the density integrates over the upper hemisphere to 1 minus its chance).
  std::optional<BrdfSample> sample(const Vec3& wo, double u_select, double u1, double u2) const;
  double pdf(const Vec3& wo, const Vec3& wi) const;

  // Throws cider::Error(source, ...) if rho_d or F0 is outside [0, 1] or alpha outside
  // [kMinAlpha, 1].
  void validate(const std::string& source) const;

 private:
  double specular_probability(const Vec3& wo) const;
};

}  // namespace cider
