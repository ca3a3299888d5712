#pragma once
// Spatially varying reflectance: the glTF extensions "CIDER_lafortune" and "CIDER_microfacet"
// (docs/scene-format.md). A MaterialField maps a surface point's texture coordinate to a BRDF
// of its family by blending a base parameter set with an alternative one through a
// documented procedural weight.
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>

#include "cider/reflectance.h"
#include "cider/subsurface.h"

namespace cider {

enum class FieldType { Constant, UvWaves, Checker };

struct MaterialField {
  std::string name;
  Family family = Family::Lafortune;
  Lafortune base, alt;          // family Lafortune; alt is used only by non-constant fields
  Microfacet microfacet, microfacet_alt;  // family Microfacet (the same roles)
  FieldType type = FieldType::Constant;
  // uv_waves: w = smoothstep(-h, h, sin(2 pi (fu u + pu)) sin(2 pi (fv v + pv)))
  Vec2 frequency{1, 1}, phase{0, 0};
  double sharpness = 1.0;
  // checker: a cols x rows board inside a margin (uv units) of base; square (0, 0) is alt.
  int cols = 8, rows = 8;
  double margin = 0.0;
  // A subsurface-scattering plastic (extension CIDER_plastic) instead of a Lafortune BRDF:
  // the renderer shades it with the random walk; `base` stays black.
  std::optional<PlasticMedium> plastic;

  // Blend weight of alt at uv, in [0, 1].
  double weight(const Vec2& uv) const;
  // The BRDF at uv. Lafortune: rho_d and C blended linearly, n geometrically (in log n);
  // microfacet: rho_d and F0 linearly, alpha geometrically.
  Reflectance at(const Vec2& uv) const;

  // Parses the extension object; `source` names the file and material for messages.
  // Unknown keys, wrong types and out-of-range values throw cider::Error.
  static MaterialField from_json(const nlohmann::json& ext, const std::string& source);
  // A glTF pbrMetallicRoughness material shaded as the microfacet family (extension
  // CIDER_microfacet): `base` from the material's factors, `ext` may add a field whose alt
  // holds baseColorFactor, metallicFactor and roughnessFactor.
  static MaterialField from_microfacet_json(const nlohmann::json& ext, const Microfacet& base, const std::string& source);
  // A plain Lambertian material (used for glTF materials without the extension).
  static MaterialField lambert(const Vec3& albedo, const std::string& name);
  // The CIDER_lafortune object (the CIDER_plastic object for a plastic; for a microfacet
  // material its rho_d, f0 and alpha, and the field with the alt's).
  nlohmann::json to_json() const;
  // The extension's name: CIDER_lafortune, CIDER_microfacet or CIDER_plastic.
  const char* extension() const;
};

}  // namespace cider
