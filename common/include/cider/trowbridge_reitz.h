#pragma once
// The isotropic Trowbridge-Reitz (GGX) microfacet distribution, as pbrt-v4's
// TrowbridgeReitzDistribution (Walter et al. 2007; Heitz 2014 for the masking function,
// Heitz 2018 for sampling the visible normals). One definition for the plastic's rough
// dielectric boundary (renderer/dielectric.h) and the microfacet reflectance family
// (microfacet.h).
//
// Directions and microfacet normals are local (z = the macro normal). alpha is the
// roughness of the slope distribution (pbrt's alpha; glTF's roughness r maps to r^2).
#include "cider/frame.h"

namespace cider {

class TrowbridgeReitz {
 public:
  explicit TrowbridgeReitz(double alpha) : alpha_(alpha) {}
  double alpha() const { return alpha_; }

  // D(wm) = 1 / (pi alpha^2 cos^4 (1 + tan^2 / alpha^2)^2); integrates with cos(theta_m)
  // to 1 over the hemisphere.
  double D(const Vec3& wm) const;
  // Smith's Lambda(w) = (sqrt(1 + alpha^2 tan^2) - 1) / 2; G1 = 1 / (1 + Lambda), and the
  // height-correlated G(wo, wi) = 1 / (1 + Lambda(wo) + Lambda(wi)).
  double lambda(const Vec3& w) const;
  double G1(const Vec3& w) const { return 1.0 / (1.0 + lambda(w)); }
  double G(const Vec3& wo, const Vec3& wi) const { return 1.0 / (1.0 + lambda(wo) + lambda(wi)); }
  // Density of the normals visible from w, D_w(wm) = G1(w) / |w.z| D(wm) |w . wm|, and
  // their sampling from two uniforms in [0, 1).
  double visible_pdf(const Vec3& w, const Vec3& wm) const;
  Vec3 sample_visible_normal(const Vec3& w, double u1, double u2) const;

 private:
  double alpha_;
};

}  // namespace cider
