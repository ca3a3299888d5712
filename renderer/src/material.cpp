#include "cider/material.h"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <numbers>
#include <set>

#include "cider/error.h"

namespace cider {
namespace {
using nlohmann::json;

double smoothstep(double e0, double e1, double x) {
  double t = std::clamp((x - e0) / (e1 - e0), 0.0, 1.0);
  return t * t * (3.0 - 2.0 * t);
}

void check_keys(const json& j, const std::set<std::string>& allowed, const std::string& where) {
  if (!j.is_object()) throw Error(where, "expected a JSON object");
  for (auto it = j.begin(); it != j.end(); ++it)
    if (!allowed.count(it.key())) throw Error(where, "unknown field \"" + it.key() + "\"");
}

double number(const json& j, const std::string& key, const std::string& where) {
  if (!j.contains(key)) throw Error(where, "missing field \"" + key + "\"");
  if (!j[key].is_number()) throw Error(where, "field \"" + key + "\" must be a number");
  double v = j[key].get<double>();
  if (!std::isfinite(v)) throw Error(where, "field \"" + key + "\" is not finite");
  return v;
}

template <int N>
glm::vec<N, double> vec(const json& j, const std::string& key, const std::string& where) {
  if (!j.contains(key)) throw Error(where, "missing field \"" + key + "\"");
  const json& a = j[key];
  if (!a.is_array() || a.size() != N)
    throw Error(where, "field \"" + key + "\" must be an array of " + std::to_string(N) + " numbers");
  glm::vec<N, double> v;
  for (int i = 0; i < N; ++i) {
    if (!a[i].is_number()) throw Error(where, "field \"" + key + "\" must hold numbers");
    v[i] = a[i].get<double>();
  }
  return v;
}

Lafortune parse_brdf(const json& j, const std::string& where, const std::set<std::string>& extra) {
  std::set<std::string> keys = {"rho_d", "lobes"};
  keys.insert(extra.begin(), extra.end());
  check_keys(j, keys, where);
  Lafortune b;
  b.rho_d = vec<3>(j, "rho_d", where);
  if (j.contains("lobes")) {
    const json& lobes = j["lobes"];
    if (!lobes.is_array()) throw Error(where, "field \"lobes\" must be an array");
    if (lobes.size() > Lafortune::kMaxModelLobes)
      throw Error(where, "field \"lobes\" has " + std::to_string(lobes.size()) +
                             " lobes; at most " + std::to_string(Lafortune::kMaxModelLobes));
    b.lobe_count = static_cast<int>(lobes.size());
    for (int k = 0; k < b.lobe_count; ++k) {
      std::string lw = where + " lobes[" + std::to_string(k) + "]";
      check_keys(lobes[k], {"C", "n"}, lw);
      Vec3 c = vec<3>(lobes[k], "C", lw);
      b.lobes[k] = {c.x, c.y, c.z, number(lobes[k], "n", lw)};
    }
  }
  b.validate(where);
  return b;
}

json brdf_json(const Lafortune& b) {
  json j;
  j["rho_d"] = {b.rho_d.x, b.rho_d.y, b.rho_d.z};
  j["lobes"] = json::array();
  for (int k = 0; k < b.lobe_count; ++k)
    j["lobes"].push_back({{"C", {b.lobes[k].cx, b.lobes[k].cy, b.lobes[k].cz}}, {"n", b.lobes[k].n}});
  return j;
}
}  // namespace

double MaterialField::weight(const Vec2& uv) const {
  switch (type) {
    case FieldType::Constant:
      return 0.0;
    case FieldType::UvWaves: {
      constexpr double kTwoPi = 2.0 * std::numbers::pi;
      double s = std::sin(kTwoPi * (frequency.x * uv.x + phase.x)) *
                 std::sin(kTwoPi * (frequency.y * uv.y + phase.y));
      return smoothstep(-sharpness, sharpness, s);
    }
    case FieldType::Checker: {
      if (uv.x < margin || uv.x >= 1 - margin || uv.y < margin || uv.y >= 1 - margin) return 0.0;
      double span = 1.0 - 2.0 * margin;
      int i = std::min(cols - 1, static_cast<int>(std::floor((uv.x - margin) / span * cols)));
      int j = std::min(rows - 1, static_cast<int>(std::floor((uv.y - margin) / span * rows)));
      return ((i + j) % 2 == 0) ? 1.0 : 0.0;
    }
  }
  return 0.0;
}

Reflectance MaterialField::at(const Vec2& uv) const {
  const double w = type == FieldType::Constant ? 0.0 : weight(uv);
  auto mix = [w](const auto& a, const auto& b) { return (1 - w) * a + w * b; };
  auto mix_log = [w](double a, double b) { return std::exp((1 - w) * std::log(a) + w * std::log(b)); };
  if (family == Family::Microfacet) {
    if (w <= 0.0) return Reflectance::of(microfacet);
    if (w >= 1.0) return Reflectance::of(microfacet_alt);
    Microfacet m;
    m.rho_d = mix(microfacet.rho_d, microfacet_alt.rho_d);
    m.f0 = mix(microfacet.f0, microfacet_alt.f0);
    m.alpha = mix_log(microfacet.alpha, microfacet_alt.alpha);
    return Reflectance::of(m);
  }
  if (w <= 0.0) return Reflectance::of(base);
  if (w >= 1.0) return Reflectance::of(alt);
  Lafortune b = base;
  b.rho_d = mix(base.rho_d, alt.rho_d);
  for (int k = 0; k < b.lobe_count; ++k) {
    const LafortuneLobe &p = base.lobes[k], &q = alt.lobes[k];
    b.lobes[k] = {mix(p.cx, q.cx), mix(p.cy, q.cy), mix(p.cz, q.cz), mix_log(p.n, q.n)};
  }
  return Reflectance::of(b);
}

MaterialField MaterialField::lambert(const Vec3& albedo, const std::string& name) {
  MaterialField m;
  m.name = name;
  m.base.rho_d = albedo;
  m.alt = m.base;
  return m;
}

namespace {
// The field object's shape (everything but its "alt", which the family parses).
void parse_field(const json& f, const std::string& fw, MaterialField& m) {
  if (!f.is_object() || !f.contains("type") || !f["type"].is_string())
    throw Error(fw, "\"field\" must be an object with a string \"type\"");
  std::string type = f["type"].get<std::string>();
  if (!f.contains("alt")) throw Error(fw, "missing field \"alt\"");
  if (type == "uv_waves") {
    check_keys(f, {"type", "alt", "frequency", "phase", "sharpness"}, fw);
    m.type = FieldType::UvWaves;
    m.frequency = vec<2>(f, "frequency", fw);
    if (f.contains("phase")) m.phase = vec<2>(f, "phase", fw);
    if (f.contains("sharpness")) m.sharpness = number(f, "sharpness", fw);
    if (!(m.sharpness > 0 && m.sharpness <= 1)) throw Error(fw, "\"sharpness\" must be in (0, 1]");
  } else if (type == "checker") {
    check_keys(f, {"type", "alt", "squares", "margin"}, fw);
    m.type = FieldType::Checker;
    Vec2 sq = vec<2>(f, "squares", fw);
    m.cols = static_cast<int>(sq.x);
    m.rows = static_cast<int>(sq.y);
    if (m.cols < 1 || m.rows < 1 || m.cols != sq.x || m.rows != sq.y)
      throw Error(fw, "\"squares\" must be two positive integers");
    if (f.contains("margin")) m.margin = number(f, "margin", fw);
    if (!(m.margin >= 0 && m.margin < 0.5)) throw Error(fw, "\"margin\" must be in [0, 0.5)");
  } else {
    throw Error(fw, "unknown field type \"" + type + "\" (expected uv_waves or checker)");
  }
}

// The alt of a microfacet field: glTF's pbrMetallicRoughness factors (baseColorFactor may
// carry an alpha, which shading ignores).
Microfacet parse_metallic_roughness(const json& j, const std::string& where) {
  check_keys(j, {"baseColorFactor", "metallicFactor", "roughnessFactor"}, where);
  if (!j.contains("baseColorFactor") || !j["baseColorFactor"].is_array() ||
      (j["baseColorFactor"].size() != 3 && j["baseColorFactor"].size() != 4))
    throw Error(where, "field \"baseColorFactor\" must be an array of 3 or 4 numbers");
  Vec3 c;
  for (int i = 0; i < 3; ++i) {
    if (!j["baseColorFactor"][i].is_number()) throw Error(where, "field \"baseColorFactor\" must hold numbers");
    c[i] = j["baseColorFactor"][i].get<double>();
  }
  const double metallic = number(j, "metallicFactor", where), roughness = number(j, "roughnessFactor", where);
  if (!(metallic >= 0 && metallic <= 1)) throw Error(where, "\"metallicFactor\" must be in [0, 1]");
  if (!(roughness >= 0 && roughness <= 1)) throw Error(where, "\"roughnessFactor\" must be in [0, 1]");
  Microfacet m = Microfacet::from_metallic_roughness(c, metallic, roughness);
  m.validate(where);
  return m;
}

json microfacet_json(const Microfacet& m) {
  return {{"rho_d", {m.rho_d.x, m.rho_d.y, m.rho_d.z}}, {"f0", {m.f0.x, m.f0.y, m.f0.z}}, {"alpha", m.alpha}};
}
}  // namespace

MaterialField MaterialField::from_json(const json& ext, const std::string& source) {
  MaterialField m;
  m.base = parse_brdf(ext, source, {"field"});
  m.alt = m.base;
  if (!ext.contains("field")) return m;
  const json& f = ext["field"];
  const std::string fw = source + " field";
  parse_field(f, fw, m);
  m.alt = parse_brdf(f["alt"], fw + " alt", {});
  if (m.alt.lobe_count != m.base.lobe_count)
    throw Error(fw + " alt", "has " + std::to_string(m.alt.lobe_count) + " lobes but the base has " +
                                 std::to_string(m.base.lobe_count));
  return m;
}

MaterialField MaterialField::from_microfacet_json(const json& ext, const Microfacet& base, const std::string& source) {
  MaterialField m;
  m.family = Family::Microfacet;
  base.validate(source + " pbrMetallicRoughness");
  m.microfacet = m.microfacet_alt = base;
  check_keys(ext, {"field"}, source);
  if (!ext.contains("field")) return m;
  const std::string fw = source + " field";
  parse_field(ext["field"], fw, m);
  m.microfacet_alt = parse_metallic_roughness(ext["field"]["alt"], fw + " alt");
  return m;
}

const char* MaterialField::extension() const {
  if (plastic) return "CIDER_plastic";
  return family == Family::Microfacet ? "CIDER_microfacet" : "CIDER_lafortune";
}

json MaterialField::to_json() const {
  if (plastic) return plastic->to_json();  // the CIDER_plastic object
  const bool mf = family == Family::Microfacet;
  json j = mf ? microfacet_json(microfacet) : brdf_json(base);
  if (type == FieldType::Constant) return j;
  json f;
  f["alt"] = mf ? microfacet_json(microfacet_alt) : brdf_json(alt);
  if (type == FieldType::UvWaves) {
    f["type"] = "uv_waves";
    f["frequency"] = {frequency.x, frequency.y};
    f["phase"] = {phase.x, phase.y};
    f["sharpness"] = sharpness;
  } else {
    f["type"] = "checker";
    f["squares"] = {cols, rows};
    f["margin"] = margin;
  }
  j["field"] = f;
  return j;
}

}  // namespace cider
