#include "cider/rig.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <set>

#include "cider/error.h"

namespace cider {
namespace {
using nlohmann::json;
constexpr double kDeg = std::numbers::pi / 180.0;

// Field access with messages that name the file and the dotted path of the field.
struct Reader {
  const std::string& source;

  void keys(const json& j, const std::string& path, const std::set<std::string>& allowed) const {
    if (!j.is_object()) throw Error(source, "\"" + path + "\" must be an object");
    for (auto it = j.begin(); it != j.end(); ++it)
      if (!allowed.count(it.key()))
        throw Error(source, "unknown field \"" + (path.empty() ? "" : path + ".") + it.key() + "\"");
  }
  const json& child(const json& j, const std::string& path, const std::string& key) const {
    if (!j.contains(key)) throw Error(source, "missing field \"" + join(path, key) + "\"");
    return j[key];
  }
  static std::string join(const std::string& p, const std::string& k) { return p.empty() ? k : p + "." + k; }
  double num(const json& j, const std::string& path, const std::string& key, double lo, double hi) const {
    const json& v = child(j, path, key);
    if (!v.is_number()) throw Error(source, "field \"" + join(path, key) + "\" must be a number");
    double x = v.get<double>();
    if (!(x >= lo && x <= hi))
      throw Error(source, "field \"" + join(path, key) + "\" = " + fmt(x) + " is outside [" +
                              fmt(lo) + ", " + fmt(hi) + "]");
    return x;
  }
  double num_or(const json& j, const std::string& path, const std::string& key, double lo, double hi, double def) const {
    return j.contains(key) ? num(j, path, key, lo, hi) : def;
  }
  int integer(const json& j, const std::string& path, const std::string& key, int lo, int hi) const {
    double x = num(j, path, key, lo, hi);
    if (x != std::floor(x)) throw Error(source, "field \"" + join(path, key) + "\" must be an integer");
    return int(x);
  }
  std::vector<double> list(const json& j, const std::string& path, const std::string& key, double lo, double hi,
                           bool allow_empty = false) const {
    const json& v = child(j, path, key);
    if (!v.is_array() || (!allow_empty && v.empty()))
      throw Error(source, "field \"" + join(path, key) + "\" must be a non-empty array of numbers");
    std::vector<double> out;
    for (size_t i = 0; i < v.size(); ++i) {
      if (!v[i].is_number()) throw Error(source, "field \"" + join(path, key) + "\" must hold numbers");
      double x = v[i].get<double>();
      if (!(x >= lo && x <= hi))
        throw Error(source, "field \"" + join(path, key) + "[" + std::to_string(i) + "]\" = " + fmt(x) +
                                " is outside [" + fmt(lo) + ", " + fmt(hi) + "]");
      out.push_back(x);
    }
    return out;
  }
};

Vec3 rotate_y(const Vec3& v, double a) { return turntable_rotation(a) * v; }
Vec3 direction(double azimuth, double elevation) {
  return {std::sin(azimuth) * std::cos(elevation), std::sin(elevation), std::cos(azimuth) * std::cos(elevation)};
}
std::vector<double> to_rad(std::vector<double> v) {
  for (double& x : v) x *= kDeg;
  return v;
}
json to_deg(const std::vector<double>& v) {
  json a = json::array();
  for (double x : v) a.push_back(x / kDeg);
  return a;
}
}  // namespace

bool HeldOutRule::matches(const CaptureId& c) const {
  return (turntable < 0 || turntable == c.turntable) && (camera < 0 || camera == c.camera) &&
         (arm < 0 || arm == c.arm) && (lamp < 0 || lamp == c.lamp);
}

PinholeCamera Rig::camera(int turntable, int cam) const { return camera_at(turntable_angles.at(turntable), cam); }

PinholeCamera Rig::camera_at(double turntable_angle, int cam) const {
  Vec3 center(0, center_height, 0);
  Vec3 eye_lab = center + camera_radius * direction(camera_azimuth, camera_elevations.at(cam));
  Vec3 eye = rotate_y(eye_lab, -turntable_angle);
  return PinholeCamera::look_at(intrinsics, eye, center);
}

Lamp Rig::lamp(int turntable, int arm, int l) const {
  Vec3 center(0, center_height, 0);
  Vec3 lab = center + lamp_arc_radius * direction(camera_azimuth + arm_angles.at(arm), lamp_elevations.at(l));
  return {rotate_y(lab, -turntable_angles.at(turntable)), lamp_intensities.at(l), lamp_radius};
}

std::vector<Lamp> Rig::lamps(int turntable) const {
  std::vector<Lamp> out;
  for (size_t a = 0; a < arm_angles.size(); ++a)
    for (size_t l = 0; l < lamp_elevations.size(); ++l) out.push_back(lamp(turntable, int(a), int(l)));
  return out;
}

bool Rig::is_held_out(const CaptureId& c) const {
  for (const HeldOutRule& r : held_out)
    if (r.matches(c)) return true;
  return false;
}

Rig Rig::load(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw Error(path, "rig file not found or unreadable");
  json j;
  try {
    j = json::parse(f);
  } catch (const json::parse_error& e) {
    throw Error(path, std::string("malformed JSON: ") + e.what());
  }
  return from_json(j, path);
}

Rig Rig::from_json(const json& j, const std::string& source) {
  Reader r{source};
  Rig rig;
  rig.source = source;
  r.keys(j, "", {"name", "comment", "units", "center_height_m", "turntable", "cameras", "lamps", "held_out",
                 "render", "sensor", "ldr", "calibration_target"});
  if (j.contains("name") && j["name"].is_string()) rig.name = j["name"].get<std::string>();
  rig.center_height = r.num_or(j, "", "center_height_m", -10, 10, 0.05);

  const json& tt = r.child(j, "", "turntable");
  r.keys(tt, "turntable", {"angles_deg"});
  rig.turntable_angles = to_rad(r.list(tt, "turntable", "angles_deg", -360, 360));

  const json& cams = r.child(j, "", "cameras");
  r.keys(cams, "cameras", {"radius_m", "azimuth_deg", "elevations_deg", "intrinsics"});
  rig.camera_radius = r.num(cams, "cameras", "radius_m", 1e-3, 1e3);
  rig.camera_azimuth = r.num_or(cams, "cameras", "azimuth_deg", -360, 360, 0) * kDeg;
  rig.camera_elevations = to_rad(r.list(cams, "cameras", "elevations_deg", -89.9, 89.9));
  const json& k = r.child(cams, "cameras", "intrinsics");
  r.keys(k, "cameras.intrinsics", {"width", "height", "fx", "fy", "cx", "cy"});
  Intrinsics& K = rig.intrinsics;
  K.width = r.integer(k, "cameras.intrinsics", "width", 1, 16384);
  K.height = r.integer(k, "cameras.intrinsics", "height", 1, 16384);
  K.fx = r.num(k, "cameras.intrinsics", "fx", 1e-3, 1e7);
  K.fy = r.num(k, "cameras.intrinsics", "fy", 1e-3, 1e7);
  K.cx = r.num(k, "cameras.intrinsics", "cx", -1e5, 1e5);
  K.cy = r.num(k, "cameras.intrinsics", "cy", -1e5, 1e5);

  const json& lamps = r.child(j, "", "lamps");
  r.keys(lamps, "lamps", {"radius_m", "arm_angles_deg", "elevations_deg", "intensity_W_per_sr", "lamp_radius_m"});
  rig.lamp_arc_radius = r.num(lamps, "lamps", "radius_m", 1e-3, 1e3);
  rig.arm_angles = to_rad(r.list(lamps, "lamps", "arm_angles_deg", -360, 360));
  rig.lamp_elevations = to_rad(r.list(lamps, "lamps", "elevations_deg", -89.9, 89.9));
  rig.lamp_radius = r.num_or(lamps, "lamps", "lamp_radius_m", 0, 1, 0);
  if (rig.lamp_radius >= rig.lamp_arc_radius) throw Error(source, "lamps.lamp_radius_m must be smaller than lamps.radius_m");
  const json& inten = r.child(lamps, "lamps", "intensity_W_per_sr");
  if (inten.is_number()) {
    double I = r.num(lamps, "lamps", "intensity_W_per_sr", 0, 1e9);
    rig.lamp_intensities.assign(rig.lamp_elevations.size(), I);
  } else {
    rig.lamp_intensities = r.list(lamps, "lamps", "intensity_W_per_sr", 0, 1e9);
    if (rig.lamp_intensities.size() != rig.lamp_elevations.size())
      throw Error(source, "field \"lamps.intensity_W_per_sr\" has " + std::to_string(rig.lamp_intensities.size()) +
                              " values but there are " + std::to_string(rig.lamp_elevations.size()) + " lamps");
  }

  if (j.contains("held_out")) {
    const json& h = j["held_out"];
    if (!h.is_array()) throw Error(source, "field \"held_out\" must be an array of rules");
    for (size_t i = 0; i < h.size(); ++i) {
      std::string p = "held_out[" + std::to_string(i) + "]";
      r.keys(h[i], p, {"turntable", "camera", "arm", "lamp"});
      HeldOutRule rule;
      if (h[i].contains("turntable")) rule.turntable = r.integer(h[i], p, "turntable", 0, int(rig.turntable_angles.size()) - 1);
      if (h[i].contains("camera")) rule.camera = r.integer(h[i], p, "camera", 0, int(rig.camera_elevations.size()) - 1);
      if (h[i].contains("arm")) rule.arm = r.integer(h[i], p, "arm", 0, int(rig.arm_angles.size()) - 1);
      if (h[i].contains("lamp")) rule.lamp = r.integer(h[i], p, "lamp", 0, int(rig.lamp_elevations.size()) - 1);
      rig.held_out.push_back(rule);
    }
  }
  if (j.contains("calibration_target")) {
    const json& c = j["calibration_target"];
    r.keys(c, "calibration_target", {"scene", "turntable_angles_deg", "spp"});
    const json& sc = r.child(c, "calibration_target", "scene");
    if (!sc.is_string()) throw Error(source, "field \"calibration_target.scene\" must be a file name");
    rig.calibration_scene = sc.get<std::string>();
    rig.calibration_turntable_angles = to_rad(r.list(c, "calibration_target", "turntable_angles_deg", -360, 360));
    rig.calibration_spp = int(r.num_or(c, "calibration_target", "spp", 1, 4096, rig.calibration_spp));
  }
  if (j.contains("render")) {
    const json& rs = j["render"];
    r.keys(rs, "render", {"spp", "max_depth", "rr_start_depth", "seed", "tile_size", "half_float", "exr_compression"});
    RenderSettings& s = rig.render;
    if (rs.contains("spp")) s.spp = r.integer(rs, "render", "spp", 1, 1 << 16);
    if (rs.contains("max_depth")) s.max_depth = r.integer(rs, "render", "max_depth", 1, 1024);
    if (rs.contains("rr_start_depth")) s.rr_start_depth = r.integer(rs, "render", "rr_start_depth", 1, 1024);
    if (rs.contains("seed")) s.seed = uint64_t(r.num(rs, "render", "seed", 0, 9e15));
    if (rs.contains("tile_size")) s.tile_size = r.integer(rs, "render", "tile_size", 1, 1024);
    if (rs.contains("half_float")) {
      if (!rs["half_float"].is_boolean()) throw Error(source, "field \"render.half_float\" must be true or false");
      rig.half_float = rs["half_float"].get<bool>();
    }
    if (rs.contains("exr_compression")) {
      if (!rs["exr_compression"].is_string())
        throw Error(source, "field \"render.exr_compression\" must be one of none, rle, zip, piz");
      rig.exr_compression = parse_exr_compression(rs["exr_compression"].get<std::string>(), source + ": render.exr_compression");
    }
  }
  if (j.contains("sensor")) {
    try {
      rig.sensor = SensorNoise::from_json(j["sensor"], source);
    } catch (const json::exception& e) {
      throw Error(source, std::string("field \"sensor\": ") + e.what());
    }
  }
  if (j.contains("ldr")) rig.ldr = LdrSensor::from_json(j["ldr"], source);
  return rig;
}

json Rig::to_json() const {
  json held = json::array();
  for (const HeldOutRule& h : held_out) {
    json o = json::object();
    if (h.turntable >= 0) o["turntable"] = h.turntable;
    if (h.camera >= 0) o["camera"] = h.camera;
    if (h.arm >= 0) o["arm"] = h.arm;
    if (h.lamp >= 0) o["lamp"] = h.lamp;
    held.push_back(o);
  }
  json j = {
      {"name", name},
      {"center_height_m", center_height},
      {"turntable", {{"angles_deg", to_deg(turntable_angles)}}},
      {"cameras",
       {{"radius_m", camera_radius},
        {"azimuth_deg", camera_azimuth / kDeg},
        {"elevations_deg", to_deg(camera_elevations)},
        {"intrinsics",
         {{"width", intrinsics.width}, {"height", intrinsics.height}, {"fx", intrinsics.fx}, {"fy", intrinsics.fy},
          {"cx", intrinsics.cx}, {"cy", intrinsics.cy}}}}},
      {"lamps",
       {{"radius_m", lamp_arc_radius},
        {"arm_angles_deg", to_deg(arm_angles)},
        {"elevations_deg", to_deg(lamp_elevations)},
        {"intensity_W_per_sr", lamp_intensities},
        {"lamp_radius_m", lamp_radius}}},
      {"held_out", held},
      {"render",
       {{"spp", render.spp}, {"max_depth", render.max_depth}, {"rr_start_depth", render.rr_start_depth},
        {"seed", render.seed}, {"tile_size", render.tile_size}, {"half_float", half_float},
        {"exr_compression", to_string(exr_compression)}}},
      {"sensor", sensor.to_json()},
  };
  if (ldr.enabled) j["ldr"] = ldr.to_json();  // absent when off: old captures keep their hash
  // spp is always written, default or not: a capture made under another default must not
  // pass for one made now (config_hash).
  if (!calibration_scene.empty())
    j["calibration_target"] = {{"scene", calibration_scene},
                               {"turntable_angles_deg", to_deg(calibration_turntable_angles)},
                               {"spp", calibration_spp}};
  return j;
}

glm::dmat3 turntable_rotation(double angle) {
  const double c = std::cos(angle), s = std::sin(angle);
  return glm::dmat3(glm::dvec3(c, 0, -s), glm::dvec3(0, 1, 0), glm::dvec3(s, 0, c));  // columns
}

Rig Rig::with(const json& patch, const std::string& what) const {
  json j = to_json();
  j.merge_patch(patch);
  try {
    return from_json(j, source);
  } catch (const Error& e) {
    const std::string msg = e.what();
    throw Error(what, e.source().empty() ? msg : msg.substr(e.source().size() + 2));
  }
}

std::string Rig::calibration_scene_path() const {
  return (std::filesystem::path(source).parent_path() / calibration_scene).string();
}

}  // namespace cider
