#include "cider/subsurface.h"

#include <nlohmann/json.hpp>
#include <set>

#include "cider/error.h"

namespace cider {
namespace {
using nlohmann::json;
constexpr double kPi = std::numbers::pi;
}  // namespace

double hg_phase(double cos_theta, double g) {
  const double denom = 1 + g * g - 2 * g * cos_theta;
  return (1 - g * g) / (4 * kPi * denom * std::sqrt(denom));
}

Vec3 sample_hg(const Vec3& forward, double g, double u1, double u2) {
  double cos_t;
  if (std::abs(g) < 1e-3) {
    cos_t = 1 - 2 * u1;
  } else {
    const double s = (1 - g * g) / (1 - g + 2 * g * u1);
    cos_t = (1 + g * g - s * s) / (2 * g);
  }
  cos_t = std::clamp(cos_t, -1.0, 1.0);
  const double sin_t = std::sqrt(std::max(0.0, 1 - cos_t * cos_t)), phi = 2 * kPi * u2;
  return Frame::from_normal(forward).to_world({sin_t * std::cos(phi), sin_t * std::sin(phi), cos_t});
}

Vec3 cosine_direction(const Vec3& axis, double u1, double u2) {
  const double r = std::sqrt(u1), phi = 2 * kPi * u2;
  return Frame::from_normal(axis).to_world({r * std::cos(phi), r * std::sin(phi), std::sqrt(std::max(0.0, 1 - u1))});
}

PlasticMedium PlasticMedium::from_json(const json& j, const std::string& source) {
  if (!j.is_object()) throw Error(source, "expected a JSON object");
  const std::set<std::string> keys = {"albedo", "mean_free_path_m", "anisotropy", "ior", "roughness"};
  for (auto it = j.begin(); it != j.end(); ++it)
    if (!keys.count(it.key())) throw Error(source, "unknown field \"" + it.key() + "\"");
  PlasticMedium m;
  auto number = [&](const char* key, double lo, double hi, bool lo_open, bool hi_open, double& out) {
    if (!j.contains(key)) return;
    if (!j[key].is_number() || !std::isfinite(j[key].get<double>()))
      throw Error(source, std::string("field \"") + key + "\" must be a finite number");
    const double v = j[key].get<double>();
    if ((lo_open ? v <= lo : v < lo) || (hi_open ? v >= hi : v > hi))
      throw Error(source, std::string("field \"") + key + "\" = " + std::to_string(v) + " is outside " +
                              (lo_open ? "(" : "[") + std::to_string(lo) + ", " + std::to_string(hi) + (hi_open ? ")" : "]"));
    out = v;
  };
  if (j.contains("albedo")) {
    const json& a = j["albedo"];
    if (!a.is_array() || a.size() != 3) throw Error(source, "field \"albedo\" must be an array of 3 numbers");
    for (int c = 0; c < 3; ++c) {
      if (!a[c].is_number() || !(a[c].get<double>() >= 0 && a[c].get<double>() <= 1))
        throw Error(source, "field \"albedo\" must hold numbers in [0, 1]");
      m.albedo[c] = a[c].get<double>();
    }
  }
  number("mean_free_path_m", 0, 10, true, false, m.mean_free_path);
  number("anisotropy", -1, 1, true, true, m.anisotropy);
  number("ior", 1, 4, false, false, m.ior);
  number("roughness", 0, 1, false, false, m.roughness);
  return m;
}

json PlasticMedium::to_json() const {
  return {{"albedo", {albedo.x, albedo.y, albedo.z}},
          {"mean_free_path_m", mean_free_path},
          {"anisotropy", anisotropy},
          {"ior", ior},
          {"roughness", roughness}};
}

}  // namespace cider
