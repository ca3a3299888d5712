#pragma once
// A BRDF of one of the reflectance families: what a path vertex, a material's value at a
// point and a texel map hold. Each family is one class (cider/lafortune.h,
// cider/microfacet.h); this tag selects it, and eval / sample / pdf dispatch to it.
// Adding a family: its class, one enumerator here, one case in each switch of
// reflectance.cpp (docs/architecture.md, "Adding a reflectance family").
#include <optional>
#include <string>
#include <vector>

#include "cider/lafortune.h"
#include "cider/microfacet.h"

namespace cider {

enum class Family { Lafortune, Microfacet };
const std::vector<Family>& families();  // every family, in this order
const char* to_string(Family f);
// Throws cider::Error(source, ...) listing the family names.
Family parse_family(const std::string& name, const std::string& source);
std::string family_names();  // "lafortune, microfacet"
const char* family_summary(Family f);  // one line, for `cider methods`

struct Reflectance {
  Family family = Family::Lafortune;
  Lafortune lafortune;    // the BRDF when family == Lafortune
  Microfacet microfacet;  // the BRDF when family == Microfacet

  static Reflectance of(const Lafortune& l) { return {Family::Lafortune, l, {}}; }
  static Reflectance of(const Microfacet& m) { return {Family::Microfacet, {}, m}; }

  // f_r per channel in the local shading frame; 0 below either horizon.
  Vec3 eval(const Vec3& wi, const Vec3& wo) const;
  std::optional<BrdfSample> sample(const Vec3& wo, double u_select, double u1, double u2) const;
  double pdf(const Vec3& wo, const Vec3& wi) const;
  // The diffuse albedo rho_d (both families have a Lambert term).
  const Vec3& diffuse() const { return family == Family::Lafortune ? lafortune.rho_d : microfacet.rho_d; }
  void validate(const std::string& source) const;
};

}  // namespace cider
