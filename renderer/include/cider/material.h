#pragma once
// Spatially varying reflectance: the glTF extension "CIDER_lafortune" (docs/scene-format.md).
// A MaterialField maps a surface point's texture coordinate to a Lafortune BRDF by blending
// a base parameter set with an alternative one through a documented procedural weight.
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>

#include "cider/lafortune.h"
#include "cider/subsurface.h"

namespace cider {

enum class FieldType { Constant, UvWaves, Checker };

struct MaterialField {
  std::string name;
  Lafortune base, alt;          // alt is used only by non-constant fields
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
  // The BRDF at uv: rho_d and C blended linearly, n geometrically (in log n).
  Lafortune at(const Vec2& uv) const;

  // Parses the extension object; `source` names the file and material for messages.
  // Unknown keys, wrong types and out-of-range values throw cider::Error.
  static MaterialField from_json(const nlohmann::json& ext, const std::string& source);
  // A plain Lambertian material (used for glTF materials without the extension).
  static MaterialField lambert(const Vec3& albedo, const std::string& name);
  // The CIDER_lafortune object (the CIDER_plastic object for a plastic).
  nlohmann::json to_json() const;
};

}  // namespace cider
