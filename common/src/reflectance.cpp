#include "cider/reflectance.h"

#include "cider/error.h"

namespace cider {

const char* to_string(Family f) {
  switch (f) {
    case Family::Lafortune: return "lafortune";
    case Family::Microfacet: return "microfacet";
  }
  return "?";
}

const std::vector<Family>& families() {
  static const std::vector<Family> all = {Family::Lafortune, Family::Microfacet};
  return all;
}

std::string family_names() {
  std::string out;
  for (Family f : families()) out += std::string(out.empty() ? "" : ", ") + to_string(f);
  return out;
}

const char* family_summary(Family f) {
  switch (f) {
    case Family::Lafortune: return "Lambert + 1 or 2 Lafortune lobes (glazed ceramic; the paper's model)";
    case Family::Microfacet: return "Lambert + one GGX lobe with Schlick's Fresnel (glTF's metallic-roughness)";
  }
  return "?";
}

Family parse_family(const std::string& name, const std::string& source) {
  for (Family f : families())
    if (name == to_string(f)) return f;
  throw Error(source, "unknown reflectance family \"" + name + "\" (expected one of: " + family_names() + ")");
}

Vec3 Reflectance::eval(const Vec3& wi, const Vec3& wo) const {
  switch (family) {
    case Family::Lafortune: return lafortune.eval(wi, wo);
    case Family::Microfacet: return microfacet.eval(wi, wo);
  }
  return Vec3(0.0);
}

std::optional<BrdfSample> Reflectance::sample(const Vec3& wo, double u_select, double u1, double u2) const {
  switch (family) {
    case Family::Lafortune: return lafortune.sample(wo, u_select, u1, u2);
    case Family::Microfacet: return microfacet.sample(wo, u_select, u1, u2);
  }
  return std::nullopt;
}

double Reflectance::pdf(const Vec3& wo, const Vec3& wi) const {
  switch (family) {
    case Family::Lafortune: return lafortune.pdf(wo, wi);
    case Family::Microfacet: return microfacet.pdf(wo, wi);
  }
  return 0.0;
}

void Reflectance::validate(const std::string& source) const {
  switch (family) {
    case Family::Lafortune: lafortune.validate(source); return;
    case Family::Microfacet: microfacet.validate(source); return;
  }
}

}  // namespace cider
