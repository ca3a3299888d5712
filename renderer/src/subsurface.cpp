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

std::optional<GuidedConnection::Sample> GuidedConnection::sample(const RoughDielectric& d, const Vec3& v,
                                                                 const Vec3& lamp, double u1, double u2) const {
  if (!(q > 0)) return std::nullopt;
  const Frame f = Frame::from_normal(normal);
  const Vec3 lo = f.to_local(glm::normalize(lamp - v));
  if (!(lo.z > 0)) return std::nullopt;
  const auto s = d.sample_transmission(lo, u1, u2);
  if (!s) return std::nullopt;
  return Sample{f.to_world(-s->wi), q * s->pdf};  // against the refracted light: from v towards the boundary
}

double GuidedConnection::pdf(const RoughDielectric& d, const Vec3& v, const Vec3& lamp, const Vec3& w) const {
  if (!(q > 0)) return 0.0;
  const Frame f = Frame::from_normal(normal);
  const Vec3 lo = f.to_local(glm::normalize(lamp - v));
  if (!(lo.z > 0)) return 0.0;
  return q * d.transmission_pdf(lo, f.to_local(-w));
}

PlasticMedium PlasticMedium::from_json(const json& j, const std::string& source) {
  if (!j.is_object()) throw Error(source, "expected a JSON object");
  const std::set<std::string> keys = {"albedo", "mean_free_path_m", "anisotropy", "ior", "roughness", "boundary"};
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
  if (j.contains("boundary")) {
    const json& b = j["boundary"];
    if (!b.is_string() || (b != "refract" && b != "diffuse"))
      throw Error(source, "field \"boundary\" must be \"refract\" or \"diffuse\"");
    m.boundary = b == "refract" ? Boundary::refract : Boundary::diffuse;
  }
  if (m.boundary == Boundary::refract && m.roughness < kMinRefractingRoughness)
    throw Error(source, "field \"roughness\" = " + std::to_string(m.roughness) +
                            " is below 0.001: the refracting boundary needs a rough interface (a smooth one "
                            "cannot be reached from a point lamp); use \"boundary\": \"diffuse\" for a smooth one");
  if (m.boundary == Boundary::refract && m.ior < 1.001)
    throw Error(source, "field \"ior\" = " + std::to_string(m.ior) +
                            " is below 1.001: the refracting boundary reaches the lamps through the interface's "
                            "transmission lobe, which an index-matched interface does not have; use \"boundary\": "
                            "\"diffuse\"");
  return m;
}

json PlasticMedium::to_json() const {
  return {{"albedo", {albedo.x, albedo.y, albedo.z}},
          {"mean_free_path_m", mean_free_path},
          {"anisotropy", anisotropy},
          {"ior", ior},
          {"roughness", roughness},
          {"boundary", boundary == Boundary::refract ? "refract" : "diffuse"}};
}

}  // namespace cider
