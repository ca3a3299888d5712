#pragma once
// The boundary of the subsurface-scattering plastic: a rough dielectric interface between
// the outside (index 1) and the interior (index eta), Trowbridge-Reitz (GGX) microfacets
// with visible-normal sampling. Formulas as pbrt-v4 (DielectricBxDF, TrowbridgeReitz-
// Distribution, Walter et al. 2007; Heitz 2018 for the visible normals), in radiance mode.
//
// Directions are local (z = the outward normal), both pointing away from the surface
// point, as everywhere in the renderer: wo towards the previous path vertex (the camera
// side), wi towards the next (the lamp side). A direction with z < 0 is inside.
//
// Radiance mode: transmission carries the 1 / eta'^2 factor of radiance crossing an index
// change (eta' = eta entering, 1 / eta leaving), so the BSDF obeys the generalised
// reciprocity f(wo, wi) / eta_i^2 = f(wi, wo) / eta_o^2 (Veach 1997, eq. 5.14), with
// eta_o, eta_i the indices on the sides of wo and wi. A path that enters and leaves
// carries both factors, which cancel.
//
// alpha = 0 is the smooth interface (delta reflection and refraction: it can be sampled
// but has no density, so eval() returns 0 and next-event estimation cannot see it).
#include <optional>

#include "cider/frame.h"
#include "cider/trowbridge_reitz.h"

namespace cider {

// Unpolarised Fresnel reflectance for a wave arriving at cos_i (relative to the normal on
// the side of the incident wave when positive) on an interface of relative index eta =
// eta_inside / eta_outside; cos_i < 0 arrives from inside. 1 beyond the critical angle.
double fresnel_dielectric(double cos_i, double eta);

class RoughDielectric {
 public:
  RoughDielectric(double eta, double alpha) : eta_(eta), alpha_(alpha), tr_(alpha) {}
  double eta() const { return eta_; }
  double alpha() const { return alpha_; }
  bool smooth() const { return alpha_ < 1e-4; }

  // Trowbridge-Reitz pieces (cider/trowbridge_reitz.h).
  double D(const Vec3& wm) const { return tr_.D(wm); }
  double G1(const Vec3& w) const { return tr_.G1(w); }
  double G(const Vec3& wo, const Vec3& wi) const { return tr_.G(wo, wi); }
  double visible_pdf(const Vec3& w, const Vec3& wm) const { return tr_.visible_pdf(w, wm); }
  Vec3 sample_visible_normal(const Vec3& w, double u1, double u2) const { return tr_.sample_visible_normal(w, u1, u2); }

  // f(wo, wi), radiance mode; 0 for a smooth interface.
  double eval(const Vec3& wo, const Vec3& wi) const;
  // Solid-angle density of sample() at wi (0 for a smooth interface).
  double pdf(const Vec3& wo, const Vec3& wi) const;

  struct Sample {
    Vec3 wi;
    double f = 0;       // BSDF value (for a smooth interface the delta's weight / |cos|)
    double pdf = 0;     // solid-angle density (for a smooth interface the discrete probability)
    bool reflected = false;
    double weight() const;  // f |cos wi| / pdf, the throughput factor
  };
  // Chooses reflection or transmission in proportion to the Fresnel factor at the sampled
  // microfacet (uc), and the microfacet from the visible normals (u1, u2).
  std::optional<Sample> sample(const Vec3& wo, double uc, double u1, double u2) const;

  // Transmission alone (the plastic's entry, and its guided connections to the lamps): wi
  // refracted through a visible normal, f = eval(wo, wi), pdf = transmission_pdf(wo, wi), the
  // density of this sampling without the choice between reflection and transmission (so
  // weight() = (1 - F) G / G1 / eta'^2). nullopt on total internal reflection or a sample on
  // the wrong side; for a smooth interface the refraction about +z with the delta's weight.
  std::optional<Sample> sample_transmission(const Vec3& wo, double u1, double u2) const;
  double transmission_pdf(const Vec3& wo, const Vec3& wi) const;  // 0 unless wo.z wi.z < 0; 0 if smooth

 private:
  double eta_, alpha_;
  TrowbridgeReitz tr_;
};

}  // namespace cider
