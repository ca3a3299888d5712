#include "cider/capture.h"

#include <tbb/parallel_for.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <numbers>
#include <map>
#include <set>
#include <regex>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "cider/error.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/progress.h"
#include "cider/image_io.h"
#include "cider/rng.h"
#include "cider/ldr.h"
#include "cider/preflight.h"

namespace cider {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// 2: the manifest records every finished file ("files": size and hash). Version 1 captures
// are still read; resuming one renders its views again (nothing is recorded to check).
constexpr int kFormatVersion = 2;

void write_json_atomic(const std::string& path, const json& j) { write_file_atomic(path, j.dump(2) + "\n"); }

// The files a glTF scene is made of: the .gltf/.glb itself, then the buffers and images it
// references by relative URI (data: URIs are inside the file).
std::vector<std::string> scene_uris(const std::string& scene_path) {
  std::vector<std::string> uris;
  if (fs::path(scene_path).extension() != ".gltf") return uris;
  json g = json::parse(read_file(scene_path), nullptr, false);
  for (const char* key : {"buffers", "images"}) {
    if (!g.is_object() || !g.contains(key)) continue;
    for (const json& b : g[key]) {
      if (!b.contains("uri") || !b["uri"].is_string()) continue;
      std::string uri = b["uri"].get<std::string>();
      if (uri.rfind("data:", 0) != 0) uris.push_back(uri);
    }
  }
  return uris;
}

// Copies the glTF and the files it references (buffers, images) into dir (checked writes,
// recorded in the ledger under `prefix`); returns the copied glTF's file name. The copy makes
// the capture self-contained ground truth.
std::string copy_scene(const std::string& scene_path, const fs::path& dir, const std::string& prefix, FileLedger& ledger) {
  fs::create_directories(dir);
  fs::path src(scene_path);
  auto copy = [&](const fs::path& from, const std::string& name) {
    fs::create_directories((dir / name).parent_path());
    ledger.add(prefix + name, write_file_atomic((dir / name).string(), read_file(from.string())));
  };
  copy(src, src.filename().string());
  for (const std::string& uri : scene_uris(scene_path)) copy(src.parent_path() / uri, uri);
  return src.filename().string();
}

json mat3_json(const glm::dmat3& R) {
  json rows = json::array();
  for (int r = 0; r < 3; ++r) rows.push_back({R[0][r], R[1][r], R[2][r]});
  return rows;
}
json vec3_json(const Vec3& v) { return {v.x, v.y, v.z}; }

json conventions() {
  return {
      {"units", "lengths in metres, angles in degrees in this file (radians in code), radiance in W m^-2 sr^-1, "
                "lamp radiant intensity in W sr^-1"},
      {"world_frame", "turntable frame: turns with the object; +Y up (glTF), turntable axis = Y through the origin; "
                      "lab poses are rotated by R_y(-turntable_angle); R_y is right-handed about +Y"},
      {"camera_pose", "OpenCV: camera x right, y down, z forward; x_cam = R_world_to_camera * x_world + "
                      "t_world_to_camera; camera_center_world = -R^T t"},
      {"camera_to_opengl", "an OpenGL/glTF camera (x right, y up, looking down -z) has rotation diag(1,-1,-1) * R"},
      {"pixel_center", "OpenCV: the centre of pixel (i, j) is at continuous coordinates (i, j); pixel (i, j) "
                       "covers [i-0.5, i+0.5) x [j-0.5, j+0.5); i = column (x), j = row (y), row 0 at the top; "
                       "u = fx*x/z + cx, v = fy*y/z + cy"},
      {"image_values", "linear radiance (no tone mapping, no gamma), averaged over the pixel footprint (box "
                       "filter), one lamp lit per capture"},
      {"depth", "layer Z = camera-space z (OpenCV depth along the optical axis); layer distance = Euclidean "
                "distance from the camera centre along the ray; both 0 on the background"},
      {"normals", "layer N = unit shading normal in the world frame, flipped to face the camera"},
      {"ground_truth_sampling", "ground-truth layers come from one ray through each pixel centre (not "
                                "averaged over the footprint)"},
      {"surface_id", "index of the mesh primitive in load order (see scene.surfaces); -1 on background"},
      {"brdf", "f_r = rho_d/pi + sum_k max(0, Cx wi.x wo.x + Cy wi.y wo.y + Cz wi.z wo.z)^n in the shading "
               "frame (x = tangent, y = bitangent, z = normal); see docs/scene-format.md"},
  };
}

}  // namespace

std::string capture_image_name(const CaptureId& c) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "images/t%02d_c%02d_a%02d_l%02d.exr", c.turntable, c.camera, c.arm, c.lamp);
  return buf;
}

std::string view_truth_name(int view) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "truth/view_%03d.exr", view);
  return buf;
}

std::string bracket_name(const std::string& image_name, int exposure) {
  fs::path p(image_name);
  std::string dir = p.parent_path().string();
  if (dir == "images") dir = "ldr";
  return (fs::path(dir) / (p.stem().string() + "_e" + std::to_string(exposure) + ".png")).string();
}

std::string hdr_image_name(const std::string& image_name) {
  return (fs::path("hdr") / fs::path(image_name).filename()).string();
}

std::string calibration_hdr_name(const std::string& image_name) {
  return (fs::path("calibration") / "hdr" / fs::path(image_name).filename()).string();
}

std::vector<ChartPatch> chart_patches(const Rig& rig, int camera) {
  const PinholeCamera cam = rig.camera_at(0.0, camera);
  const Vec3 C(0, rig.center_height, 0);
  const Vec3 n = glm::normalize(cam.center() - C);
  const Vec3 right = glm::normalize(glm::cross(Vec3(0, 1, 0), n)), up = glm::cross(n, right);
  const auto& rho = color_chart_reflectance_table();
  std::vector<ChartPatch> out;
  const double pitch = 0.019;  // 15 mm patches, 4 mm gaps
  for (int row = 0; row < 4; ++row)
    for (int col = 0; col < 6; ++col) {
      const Vec3 c = C + (col - 2.5) * pitch * right + (1.5 - row) * pitch * up;
      out.push_back({c, n, rho[size_t(row * 6 + col)]});
    }
  return out;
}

std::string calibration_image_name(int turntable, int camera) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "calibration/t%02d_c%02d.exr", turntable, camera);
  return buf;
}

namespace {
// The chart as meshes: one quad per patch, each its own Lambertian material.
std::unique_ptr<Scene> chart_scene(const Rig& rig, int camera) {
  const std::vector<ChartPatch> patches = chart_patches(rig, camera);
  std::vector<Mesh> meshes;
  std::vector<MaterialField> mats;
  const Vec3 n = patches[0].normal;
  const Vec3 right = glm::normalize(glm::cross(Vec3(0, 1, 0), n)), up = glm::cross(n, right);
  const double h = 0.0075;  // half a patch
  for (size_t p = 0; p < patches.size(); ++p) {
    Mesh m;
    m.name = "patch" + std::to_string(p);
    const Vec3& c = patches[p].center;
    for (Vec3 corner : {c - h * right - h * up, c + h * right - h * up, c + h * right + h * up, c - h * right + h * up}) {
      m.positions.push_back(glm::vec3(corner));
      m.normals.push_back(glm::vec3(n));
    }
    m.indices = {0, 1, 2, 0, 2, 3};
    m.material = int(p);
    meshes.push_back(std::move(m));
    mats.push_back(MaterialField::lambert(patches[p].reflectance, "patch" + std::to_string(p)));
  }
  return Scene::from_meshes(std::move(meshes), std::move(mats), "colour chart");
}

// The LDR calibration session: every camera photographs the colour chart (brackets).
json render_chart(const Rig& rig, const fs::path& out, FileLedger& ledger) {
  fs::create_directories(out / "calibration");
  fs::create_directories(out / "ldr");
  RenderSettings rs = rig.render;
  rs.spp = std::max(rs.spp, 16);
  rs.max_depth = 1;
  rs.ground_truth = false;
  json images = json::array();
  const int n_cams = int(rig.camera_elevations.size());
  for (int c = 0; c < n_cams; ++c) {
    const PinholeCamera cam = rig.camera_at(0.0, c);
    const Lamp lamp{cam.center() + Vec3(0, 0.05, 0), rig.lamp_intensities.empty() ? 0.36 : rig.lamp_intensities[0], 0.0};
    const std::string name = "calibration/chart_c" + std::string(c < 10 ? "0" : "") + std::to_string(c) + ".exr";
    json brackets = json::array();
    for (size_t k = 0; k < rig.ldr.exposures.size(); ++k) brackets.push_back(bracket_name(name, int(k)));
    std::vector<std::string> names{name};
    for (const json& b : brackets) names.push_back(b.get<std::string>());
    if (!ledger.problem(out, names).empty()) {
      auto scene = chart_scene(rig, c);
      Integrator integ(*scene, rs);
      ViewResult r = integ.render_view(cam, std::span<const Lamp>(&lamp, 1), 200000 + uint64_t(c));
      const Image& img = r.images[0];
      ledger.add(name, write_exr((out / name).string(), img.width, img.height, {"R", "G", "B"}, img.rgb, false,
                                 rig.exr_compression));
      for (size_t k = 0; k < rig.ldr.exposures.size(); ++k)
        ledger.add(brackets[k].get<std::string>(),
                   write_png_codes((out / brackets[k].get<std::string>()).string(), img.width, img.height,
                                   rig.ldr.expose(img.rgb, c, int(k), 900000 + uint64_t(c)), rig.ldr.bits));
    }
    json patches = json::array();
    const std::vector<ChartPatch> ps = chart_patches(rig, c);
    for (const ChartPatch& p : ps)
      patches.push_back({{"center_world_m", vec3_json(p.center)}, {"normal_world", vec3_json(p.normal)},
                         {"reflectance", vec3_json(p.reflectance)}, {"size_m", 0.015}});
    images.push_back({{"camera", c}, {"view", c}, {"image", name}, {"brackets", brackets},
                      {"lamp_position_world_m", vec3_json(lamp.position)}, {"lamp_intensity_W_per_sr", lamp.intensity},
                      {"patches", patches}});
  }
  return {{"images", images},
          {"note", "each camera at turntable angle 0 photographs a Lambertian colour chart facing it, lit by a point "
                   "lamp 5 cm above the camera; `image` is the chart's true linear radiance, `brackets` what the "
                   "camera recorded"}};
}

// The calibration session (paper 3.3): the checker cube on the turntable at each calibration
// angle, seen by every camera, lit by a lamp 5 cm above each camera (the faces the camera
// sees are lit), at the rig's calibration_target.spp (64 by default: the corner error halves from 16;
// docs/calibration.md) so that corners are clean, through the rig's sensor noise when it is
// on. Returns the manifest section; skips images that exist (resume).
json render_calibration(const Rig& rig, const fs::path& out, bool progress, FileLedger& ledger, const Shard& shard = {}) {
  const std::string cube_path = rig.calibration_scene_path();
  std::unique_ptr<Scene> cube = Scene::load_gltf(cube_path);
  fs::create_directories(out / "calibration");
  // A shard renders its share of the images only; the cube's copy is the merge's.
  std::string copied = shard.whole() ? copy_scene(cube_path, out / "calibration" / "scene", "calibration/scene/", ledger)
                                     : fs::path(cube_path).filename().string();
  RenderSettings rs = rig.render;
  rs.spp = rig.calibration_spp;
  rs.max_depth = 1;
  Integrator integ(*cube, rs);
  json images = json::array();
  const int n_cams = int(rig.camera_elevations.size());
  Progress line("render", "calibration image", rig.calibration_turntable_angles.size() * size_t(n_cams), progress);
  for (size_t a = 0; a < rig.calibration_turntable_angles.size(); ++a)
    for (int c = 0; c < n_cams; ++c) {
      double angle = rig.calibration_turntable_angles[a];
      PinholeCamera cam = rig.camera_at(angle, c);
      Lamp lamp{cam.center() + Vec3(0, 0.05, 0), 0.5, 0.0};
      std::string name = calibration_image_name(int(a), c);
      json brackets = json::array();
      if (rig.ldr.enabled)
        for (size_t e = 0; e < rig.ldr.exposures.size(); ++e) brackets.push_back(bracket_name(name, int(e)));
      std::vector<std::string> names{name};
      for (const json& b : brackets) names.push_back(b.get<std::string>());
      if (shard.covers(a * n_cams + c) && !ledger.problem(out, names).empty()) {
        ViewResult r = integ.render_view(cam, std::span<const Lamp>(&lamp, 1), 100000 + a * n_cams + c);
        Image& img = r.images[0];
        // The rig's sensor sees the calibration session too (its own noise streams), and an
        // LDR camera records it as brackets, from which the calibration must work.
        rig.sensor.apply(img.rgb, (uint64_t(1) << 40) + a * n_cams + c);
        for (size_t e = 0; e < brackets.size(); ++e)
          ledger.add(brackets[e].get<std::string>(),
                     write_png_codes((out / brackets[e].get<std::string>()).string(), img.width, img.height,
                                     rig.ldr.expose(img.rgb, c, int(e), (uint64_t(1) << 41) + a * n_cams + c), rig.ldr.bits));
        ledger.add(name, write_exr((out / name).string(), img.width, img.height, {"R", "G", "B"}, img.rgb, false,
                                   rig.exr_compression));
      }
      json entry = {{"turntable", a}, {"camera", c}, {"turntable_angle_deg", angle * 180 / std::numbers::pi},
                    {"image", name}, {"lamp_position_world_m", vec3_json(lamp.position)},
                    {"lamp_intensity_W_per_sr", lamp.intensity}};
      if (rig.ldr.enabled) entry["brackets"] = brackets;
      images.push_back(entry);
      line.update(double(images.size()));
    }
  line.finish();
  json session = {{"scene", "calibration/scene/" + copied},
                  {"turntable_angles_deg", json::array()},
                  {"images", images},
                  {"lighting", "one point lamp 5 cm above the camera, 0.5 W/sr"},
                  {"world_frame", "turntable frame at the image's calibration angle (the cube rests on the turntable)"}};
  if (rig.ldr.enabled)
    session["note"] = "LDR sensor: `image` is the true linear radiance, `brackets` what the camera recorded; cider "
                      "calibrate merges them into calibration/hdr/ with the recovered response and estimates the "
                      "poses from those";
  return session;
}
}  // namespace

PinholeCamera camera_from_view(const json& v, const std::string& source) {
  PinholeCamera c;
  try {
    const json& k = v.at("intrinsics");
    c.K = {k.at("width").get<int>(), k.at("height").get<int>(), k.at("fx").get<double>(), k.at("fy").get<double>(),
           k.at("cx").get<double>(), k.at("cy").get<double>()};
    for (int r = 0; r < 3; ++r) {
      for (int col = 0; col < 3; ++col) c.R[col][r] = v.at("R_world_to_camera").at(r).at(col).get<double>();
      c.t[r] = v.at("t_world_to_camera").at(r).get<double>();
    }
  } catch (const json::exception& e) {
    throw Error(source, "view " + std::to_string(v.value("view", -1)) + ": malformed camera: " + e.what());
  }
  return c;
}

namespace {
json rig_entries(const Rig& rig);

json read_manifest_json(const std::string& capture_dir) {
  std::string path = (fs::path(capture_dir) / "manifest.json").string();
  if (!fs::exists(path)) throw Error(path, "no manifest: not a capture folder");
  json m;
  try {
    m = json::parse(read_file(path));
  } catch (const json::parse_error& e) {
    throw Error(path, std::string("malformed JSON: ") + e.what());
  }
  check_format(m, path, "cider-capture", 1, kFormatVersion);
  return m;
}

// Where `found` differs from what the rig gives (`expected`), as "path = found where its rig
// gives expected"; "" when it does not. Numbers agree to 1e-9 relative (degrees in the rig's
// JSON become radians and back); keys the rig does not give are not compared.
std::string difference(const json& found, const json& expected, const std::string& path) {
  auto shown = [](const json& j) {
    std::string t = j.dump();
    return t.size() > 80 ? t.substr(0, 77) + "..." : t;
  };
  if (expected.is_number()) {
    if (found.is_number()) {
      const double a = found.get<double>(), b = expected.get<double>();
      if (std::abs(a - b) <= 1e-9 * std::max(1.0, std::abs(b))) return "";
    }
  } else if (expected.is_object()) {
    if (found.is_object()) {
      for (const auto& [k, v] : expected.items()) {
        if (!found.contains(k)) return path + "." + k + " is missing (its rig gives " + shown(v) + ")";
        if (std::string d = difference(found[k], v, path + "." + k); !d.empty()) return d;
      }
      return "";
    }
  } else if (expected.is_array()) {
    if (found.is_array() && found.size() == expected.size()) {
      for (size_t i = 0; i < expected.size(); ++i)
        if (std::string d = difference(found[i], expected[i], path + "[" + std::to_string(i) + "]"); !d.empty()) return d;
      return "";
    }
    if (found.is_array())
      return path + " holds " + std::to_string(found.size()) + " entries where its rig gives " + std::to_string(expected.size());
  } else if (found == expected) {
    return "";
  }
  return path + " = " + shown(found) + " where its rig gives " + shown(expected);
}

// A path a manifest names inside its capture folder: relative, without "..".
bool inside_folder(const std::string& rel) {
  const fs::path p(rel);
  if (rel.empty() || p.is_absolute()) return false;
  for (const fs::path& part : p)
    if (part == "..") return false;
  return true;
}
}  // namespace

void check_manifest(const json& m, const std::string& mpath) {
  auto field = [&](const char* key, json::value_t type, const char* what) -> const json& {
    if (!m.contains(key)) throw Error(mpath, std::string("lacks the field \"") + key + "\"");
    if (m[key].type() != type) throw Error(mpath, std::string("field \"") + key + "\" must be " + what);
    return m[key];
  };
  const std::string status = field("status", json::value_t::string, "a string").get<std::string>();
  if (status != "complete" && status != "incomplete")
    throw Error(mpath, "field \"status\" = \"" + status + "\": must be \"complete\" or \"incomplete\"");
  field("config_hash", json::value_t::string, "a string");
  const json& files = field("files", json::value_t::object, "an object of file records");
  const FileLedger ledger = FileLedger::from_json(files, mpath);
  for (const auto& [name, rec] : files.items())
    if (!inside_folder(name)) throw Error(mpath, "files: \"" + name + "\" is not a path inside the capture folder");
  const json& scene = field("scene", json::value_t::object, "an object");
  if (!scene.contains("file") || !scene["file"].is_string() || !inside_folder(scene["file"].get<std::string>()))
    throw Error(mpath, "scene.file must name the scene copy inside the capture folder");
  const Rig rig = Rig::from_json(field("rig", json::value_t::object, "an object"), mpath + ": rig");
  const json expected = rig_entries(rig);
  for (const char* key : {"views", "lamps", "captures"}) {
    field(key, json::value_t::array, "an array");
    if (std::string d = difference(m[key], expected[key], key); !d.empty())
      throw Error(mpath, d + ": the manifest was edited after rendering (render the capture again, or restore the file)");
  }
  if (status == "complete") {
    std::vector<std::string> names;
    for (const json& c : m["captures"]) names.push_back(c["image"].get<std::string>());
    for (const json& v : m["views"]) names.push_back(v["truth"].get<std::string>());
    for (const std::string& n : names)
      if (!ledger.has(n)) throw Error(mpath, "is complete but does not record " + n + " in \"files\"");
  }
}

nlohmann::json load_manifest(const std::string& capture_dir) {
  json m = read_manifest_json(capture_dir);
  check_manifest(m, (fs::path(capture_dir) / "manifest.json").string());
  return m;
}

std::string capture_problem(const std::string& capture_dir) {
  try {
    const json m = load_manifest(capture_dir);
    std::vector<std::string> names;
    for (const auto& [name, rec] : m["files"].items()) names.push_back(name);
    const std::string p = FileLedger::from_json(m["files"], "manifest.json").problem(capture_dir, names);
    return p.empty() ? p : (fs::path(capture_dir) / p).string();
  } catch (const Error& e) {
    return e.what();
  }
}

CaptureFiles::CaptureFiles(const std::string& capture_dir, const json& manifest)
    : dir_(capture_dir), capture_(FileLedger::from_json(manifest.at("files"), (fs::path(capture_dir) / "manifest.json").string())) {}

std::string CaptureFiles::path(const std::string& relative) const { return (fs::path(dir_) / relative).string(); }

FileRecord CaptureFiles::record(const std::string& relative, std::string& record_file) const {
  record_file = (fs::path(dir_) / "manifest.json").string();
  if (auto r = capture_.find(relative)) return *r;
  const bool merged = relative.starts_with("hdr/") || relative.starts_with("calibration/hdr/");
  if (merged) {
    record_file = (fs::path(dir_) / "calibration" / "sensor_calibration.json").string();
    if (!fs::exists(record_file))
      throw Error(path(relative), "the capture has LDR brackets; run cider calibrate first (it merges them into hdr/)");
    std::call_once(merged_read_, [&] {
      json j;
      try {
        j = json::parse(read_file(record_file));
      } catch (const json::parse_error& e) {
        throw Error(record_file, std::string("malformed JSON: ") + e.what() + " (cider calibrate merges the images again)");
      }
      if (!j.is_object() || !j.contains("files"))
        throw Error(record_file, "lacks \"files\", the records of the merged HDR images (cider calibrate merges them again)");
      merged_ = FileLedger::from_json(j["files"], record_file);
    });
    if (auto r = merged_.find(relative)) return *r;
  }
  throw Error(path(relative), "is not recorded in " + record_file + ": not a file this capture wrote" +
                                  (merged ? " (run cider calibrate again to merge it)" : ""));
}

ExrImage CaptureFiles::exr(const std::string& relative) const {
  std::string record_file;
  const FileRecord r = record(relative, record_file);
  return read_exr(path(relative), r, record_file);
}

std::vector<uint16_t> CaptureFiles::png_codes(const std::string& relative, int& width, int& height) const {
  std::string record_file;
  const FileRecord r = record(relative, record_file);
  return read_png_codes(path(relative), r, record_file, width, height);
}

bool is_capture_file(const std::string& rel, const std::set<std::string>& listed) {
  if (listed.count(rel)) return true;
  static const std::regex kNames(
      "manifest\\.json|(images|hdr)/t\\d+_c\\d+_a\\d+_l\\d+\\.exr|ldr/t\\d+_c\\d+_a\\d+_l\\d+_e\\d+\\.png|"
      "truth/view_\\d+\\.exr|calibration/(t\\d+_c\\d+|chart_c\\d+)(_e\\d+\\.png|\\.exr)|"
      "calibration/hdr/(t\\d+_c\\d+|chart_c\\d+)\\.exr|calibration/(cameras_estimated|sensor_calibration)\\.json|"
      "shards/render_\\d+_of_\\d+\\.json");
  // Temporaries of earlier versions were NAME.partial.
  const std::string name = rel.ends_with(".partial") ? rel.substr(0, rel.size() - 8) : rel;
  return std::regex_match(name, kNames);
}

// What the renderer computes for a given scene and rig: raised when the light transport
// changes (2: the refracting plastic boundary, the smooth-shaded terminator), so that a resume
// never mixes images of two models.
constexpr const char* kLightTransportModel = "cider light transport 2";

std::string capture_config_hash(const std::string& scene_path, const Rig& rig) {
  // A scene's glTF and every file it references, by content.
  auto hash_scene = [](const std::string& path, uint64_t h) {
    h = hash_bytes(read_file(path), h);
    const fs::path dir = fs::path(path).parent_path();
    for (const std::string& uri : scene_uris(path)) h = hash_bytes(read_file((dir / uri).string()), h);
    return h;
  };
  uint64_t h = hash_scene(scene_path, hash_bytes(kLightTransportModel, 0));
  // The calibration cube by content too (the rig names it by path only): a changed cube must
  // not keep the old calibration images on resume.
  if (!rig.calibration_scene.empty())
    h = hash_scene(rig.calibration_scene_path(), h);
  return hex16(hash_bytes(rig.to_json().dump(), h));
}

namespace {

// A render shard's record (CaptureOptions::shard): the files of its finished views and
// calibration images, the views' rays, its time. Written after each view, so a killed shard
// resumes from it.
fs::path shard_record_path(const fs::path& out, const Shard& sh) { return out / "shards" / sh.record_name("render"); }

// The render shard records in `out`/shards, in name order (parsed; malformed ones refused).
std::vector<std::pair<fs::path, json>> shard_records(const fs::path& out) {
  std::vector<std::pair<fs::path, json>> records;
  for (const fs::path& p : shard_record_files(out / "shards", "render")) {
    json r = json::parse(read_file(p.string()), nullptr, false);
    if (r.is_discarded() || !r.is_object() || r.value("format", "") != "cider-render-shard" || !r.contains("files"))
      throw Error(p.string(), "is not a render shard record; delete it and render that shard again");
    records.push_back({p, std::move(r)});
  }
  return records;
}

json rays_json(const RayCounts& r) {
  return {{"camera", r.camera}, {"shadow", r.shadow}, {"bounce", r.bounce}, {"ground_truth", r.ground_truth},
          {"camera_saved_by_sharing", r.camera_saved}};
}
RayCounts rays_from_json(const json& j) {
  RayCounts r;
  r.camera = j.value("camera", uint64_t(0));
  r.shadow = j.value("shadow", uint64_t(0));
  r.bounce = j.value("bounce", uint64_t(0));
  r.ground_truth = j.value("ground_truth", uint64_t(0));
  r.camera_saved = j.value("camera_saved_by_sharing", uint64_t(0));
  return r;
}

// What an existing manifest (or render shards' records) in `out` allows (resume, or --force:
// its own files removed); returns the finished files an earlier run of the same capture, or
// its shards, recorded. `shards` gets the shard records of this capture (a shard: its own).
FileLedger prepare_capture_folder(const fs::path& out, const std::string& hash_hex, const CaptureOptions& opt,
                                  std::vector<std::pair<fs::path, json>>& shards) {
  const fs::path manifest_path = out / "manifest.json";
  const bool sharded = !opt.shard.whole();
  if (sharded && opt.force)
    throw Error("--shard", "cannot be combined with --force (it would delete the other shards' views); remove the "
                           "capture with a render without --shard and --force, then start the shards");
  FileLedger ledger;
  bool other = false;  // the folder holds another capture's files
  // The files the capture it replaces recorded (the scene copies are known by these alone).
  std::set<std::string> listed;
  if (fs::exists(manifest_path)) {
    json old = read_manifest_json(out.string());
    if (old.contains("files") && old["files"].is_object())
      for (const auto& [name, rec] : old["files"].items()) listed.insert(name);
    bool same = old.value("config_hash", "") == hash_hex;
    if (!opt.force && !opt.resume && !sharded)
      throw Error(manifest_path.string(), "already holds a capture; pass --resume to continue it or --force to replace it");
    if (!opt.force && !same)
      throw Error(manifest_path.string(), "holds a capture of a different scene, rig or renderer model (config_hash " +
                                              old.value("config_hash", "?") + " vs " + hash_hex + "); use --force to replace it");
    if (same && old.contains("files")) ledger = FileLedger::from_json(old["files"], manifest_path.string());
    other = !same;
  }
  std::vector<std::pair<fs::path, json>> found = shard_records(out);
  for (auto& [path, r] : found) {
    if (r.contains("files") && r["files"].is_object())
      for (const auto& [name, rec] : r["files"].items()) listed.insert(name);
    const std::string h = r.value("config_hash", "");
    if (h != hash_hex) {
      if (!opt.force)
        throw Error(path.string(), "is a shard of a different scene, rig or renderer model (config_hash " + h + " vs " + hash_hex +
                                       "); use --force to replace that capture");
      other = true;
      continue;
    }
    // A shard resumes only from its own record; a merge takes every shard's.
    if (sharded && path != shard_record_path(out, opt.shard)) continue;
    if (!sharded && !opt.resume && !opt.force)
      throw Error(path.string(), "holds a render shard of this capture; pass --resume to merge the shards");
    if (!r["files"].is_object()) throw Error(path.string(), "field \"files\" must be an object of file records");
    for (const auto& [name, rec] : r["files"].items())
      ledger.add(name, FileRecord::from_json(rec, path.string() + ": files." + name));
    shards.push_back({path, r});
  }
  if (opt.force && other) {
    remove_owned_files(out, [&](const std::string& rel) { return is_capture_file(rel, listed); }, "a capture");
    ledger = FileLedger();
    shards.clear();
  }
  return ledger;
}

// The manifest's views, lamps and captures: all of them follow from the rig.
json rig_entries(const Rig& rig) {
  json views = json::array(), captures = json::array(), lamps_json = json::array();
  const int n_views = rig.view_count();
  int n_cams = int(rig.camera_elevations.size());
  for (int t = 0; t < int(rig.turntable_angles.size()); ++t)
    for (int a = 0; a < int(rig.arm_angles.size()); ++a)
      for (int l = 0; l < int(rig.lamp_elevations.size()); ++l) {
        Lamp lp = rig.lamp(t, a, l);
        lamps_json.push_back({{"turntable", t}, {"arm", a}, {"lamp", l}, {"position_world_m", vec3_json(lp.position)},
                              {"intensity_W_per_sr", lp.intensity}, {"radius_m", lp.radius}});
      }
  for (int v = 0; v < n_views; ++v) {
    int t = v / n_cams, c = v % n_cams;
    PinholeCamera cam = rig.camera(t, c);
    const Intrinsics& K = cam.K;
    views.push_back({{"view", v}, {"turntable", t}, {"camera", c},
                     {"turntable_angle_deg", rig.turntable_angles[t] * 180.0 / std::numbers::pi},
                     {"intrinsics", {{"width", K.width}, {"height", K.height}, {"fx", K.fx}, {"fy", K.fy}, {"cx", K.cx}, {"cy", K.cy}}},
                     {"R_world_to_camera", mat3_json(cam.R)}, {"t_world_to_camera", vec3_json(cam.t)},
                     {"camera_center_world_m", vec3_json(cam.center())}, {"truth", view_truth_name(v)}});
    for (int a = 0; a < int(rig.arm_angles.size()); ++a)
      for (int l = 0; l < int(rig.lamp_elevations.size()); ++l) {
        CaptureId id{t, c, a, l};
        Lamp lp = rig.lamp(t, a, l);
        captures.push_back({{"index", captures.size()}, {"view", v}, {"turntable", t}, {"camera", c}, {"arm", a}, {"lamp", l},
                            {"image", capture_image_name(id)}, {"held_out", rig.is_held_out(id)},
                            {"lamp_position_world_m", vec3_json(lp.position)}, {"lamp_intensity_W_per_sr", lp.intensity}});
        if (rig.ldr.enabled) {
          json br = json::array();
          for (size_t e = 0; e < rig.ldr.exposures.size(); ++e) br.push_back(bracket_name(capture_image_name(id), int(e)));
          captures.back()["brackets"] = br;
        }
      }
  }
  return {{"views", views}, {"lamps", lamps_json}, {"captures", captures}};
}

// The manifest's parts that do not change while the capture renders: format, scene, rig,
// image formats, and every view, lamp and capture.
json static_manifest(const Scene& scene, const std::string& scene_path, const std::string& scene_file, const Rig& rig,
                     const std::string& hash_hex, const std::vector<std::string>& warnings) {
  const json rig_json = rig.to_json();
  // Static manifest parts.
  json manifest;
  manifest["format"] = "cider-capture";
  manifest["format_version"] = kFormatVersion;
  manifest["software"] = software_json();
  manifest["config_hash"] = hash_hex;
  manifest["status"] = "incomplete";
  manifest["warnings"] = warnings;  // preflight (docs/reliability.md)
  manifest["files"] = json::object();
  manifest["conventions"] = conventions();
  json surfaces = json::array();
  for (size_t i = 0; i < scene.meshes().size(); ++i) {
    const Mesh& m = scene.meshes()[i];
    surfaces.push_back({{"id", i}, {"name", m.name}, {"material", scene.materials()[m.material].name},
                        {"triangles", m.triangle_count()}, {"has_uv", !m.uvs.empty()}, {"has_tangents", !m.tangents.empty()}});
  }
  json materials = json::array();
  for (const MaterialField& f : scene.materials())
    materials.push_back({{"name", f.name}, {f.extension(), f.to_json()}});
  manifest["scene"] = {{"file", "scene/" + scene_file}, {"source", scene_path}, {"triangles", scene.triangle_count()},
                       {"bounds_min_m", vec3_json(scene.bounds_min())}, {"bounds_max_m", vec3_json(scene.bounds_max())},
                       {"surfaces", surfaces}, {"materials", materials},
                       {"ground_truth_brdf", "evaluate the scene's material (CIDER_lafortune or CIDER_microfacet) of surface_id at the uv of a "
                                             "point (truth layers or resampled texels): cider::MaterialField::at(uv)"}};
  manifest["rig"] = rig_json;
  manifest["image_format"] = {{"container", std::string("OpenEXR, ") + to_string(rig.exr_compression) + " compression"},
                              {"pixel_type", rig.half_float ? "half" : "float"},
                              {"channels", {"R", "G", "B"}}, {"values", "linear radiance W m^-2 sr^-1"},
                              {"noise", rig.sensor.enabled ? "Poisson-Gaussian, see rig.sensor" : "none (Monte Carlo only)"}};
  manifest["truth_format"] = {{"container", std::string("OpenEXR float, ") + to_string(rig.exr_compression) + " compression"},
                              {"channels", {"Z", "distance", "P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "mask", "surface_id", "prim_id", "uv.U", "uv.V"}}};

  manifest.update(rig_entries(rig));
  if (rig.ldr.enabled) {
    manifest["ldr"] = rig.ldr.to_json();
    manifest["ldr"]["note"] = "images/ hold the true linear radiance; ldr/ what the cameras recorded (PNG codes, "
                              "12-bit codes stored as 16-bit values 0..4095); the calibration stage merges them into hdr/";
  }
  return manifest;
}

// The views to render: all, or the ones asked for (checked).
std::vector<int> views_to_render(const CaptureOptions& opt, int n_views) {
  std::vector<int> todo;
  if (opt.only_views.empty()) {
    for (int v = 0; v < n_views; ++v) todo.push_back(v);
  } else {
    for (int v : opt.only_views) {
      if (v < 0 || v >= n_views) throw Error("--views", "view " + std::to_string(v) + " does not exist (0.." + std::to_string(n_views - 1) + ")");
      todo.push_back(v);
    }
  }
  return todo;
}

// A rendered view's files, each written atomically and recorded: truth first, images after
// (with the sensor's noise and, with the LDR sensor, the brackets).
void write_view(const fs::path& out, const Rig& rig, int v, ViewResult& res, FileLedger& ledger) {
  const int n_cams = int(rig.camera_elevations.size()), per_view = rig.lamps_per_view();
  const int t = v / n_cams, c = v % n_cams;
  const GroundTruth& g = res.truth;
  size_t np = size_t(g.width) * g.height;
  std::vector<float> layers(np * 13);
  for (size_t p = 0; p < np; ++p) {
    float* o = &layers[13 * p];
    o[0] = g.z[p]; o[1] = g.distance[p];
    o[2] = g.position[3 * p]; o[3] = g.position[3 * p + 1]; o[4] = g.position[3 * p + 2];
    o[5] = g.normal[3 * p]; o[6] = g.normal[3 * p + 1]; o[7] = g.normal[3 * p + 2];
    o[8] = g.mask[p]; o[9] = g.surface_id[p]; o[10] = g.prim_id[p]; o[11] = g.uv[2 * p]; o[12] = g.uv[2 * p + 1];
  }
  ledger.add(view_truth_name(v),
             write_exr((out / view_truth_name(v)).string(), g.width, g.height,
                       {"Z", "distance", "P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "mask", "surface_id", "prim_id", "uv.U", "uv.V"},
                       layers, false, rig.exr_compression));
  // Noise and EXR compression are per image and independent: run them in parallel.
  tbb::parallel_for(0, per_view, [&](int k) {
    CaptureId id{t, c, k / int(rig.lamp_elevations.size()), k % int(rig.lamp_elevations.size())};
    Image& img = res.images[k];
    rig.sensor.apply(img.rgb, uint64_t(v) * per_view + k);
    if (rig.ldr.enabled)
      for (size_t e = 0; e < rig.ldr.exposures.size(); ++e) {
        const std::string name = bracket_name(capture_image_name(id), int(e));
        ledger.add(name, write_png_codes((out / name).string(), img.width, img.height,
                                         rig.ldr.expose(img.rgb, c, int(e), uint64_t(v) * per_view + k), rig.ldr.bits));
      }
    ledger.add(capture_image_name(id), write_exr((out / capture_image_name(id)).string(), img.width, img.height,
                                                 {"R", "G", "B"}, img.rgb, rig.half_float, rig.exr_compression));
  });
}

}  // namespace

namespace {
// Every file view v writes: its truth layers, and per lamp its image (after its LDR brackets).
std::vector<std::string> view_file_names(const Rig& rig, int v) {
  const int n_cams = int(rig.camera_elevations.size()), n_lamps = int(rig.lamp_elevations.size());
  std::vector<std::string> names{view_truth_name(v)};
  for (int k = 0; k < rig.lamps_per_view(); ++k) {
    const std::string image = capture_image_name({v / n_cams, v % n_cams, k / n_lamps, k % n_lamps});
    if (rig.ldr.enabled)
      for (size_t e = 0; e < rig.ldr.exposures.size(); ++e) names.push_back(bracket_name(image, int(e)));
    names.push_back(image);
  }
  return names;
}

// The manifest's timings_s and rays, from the summary.
void record_timings(json& manifest, const CaptureSummary& sum, const json& per_view_times) {
  std::time_t now = std::time(nullptr);
  char date[32];
  std::strftime(date, sizeof date, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  manifest["timings_s"] = {{"finished_utc", date},        {"load", sum.seconds_load},
                           {"render", sum.seconds_render}, {"write", sum.seconds_write},
                           {"total", sum.seconds_total},  {"views_rendered", sum.views_rendered},
                           {"views_skipped_as_done", sum.views_skipped}, {"per_view", per_view_times}};
  json redone = json::array();
  for (const auto& [v, why] : sum.views_redone) redone.push_back({{"view", v}, {"why", why}});
  manifest["timings_s"]["views_rendered_again"] = redone;
  manifest["rays"] = rays_json(sum.rays);
}
}  // namespace

CaptureSummary render_capture(const std::string& scene_path, const Rig& rig, const CaptureOptions& opt) {
  auto t_start = std::chrono::steady_clock::now();
  CaptureSummary sum;
  fs::path out(opt.out_dir);
  fs::path manifest_path = out / "manifest.json";
  sum.manifest_path = manifest_path.string();
  const FolderLock lock(out, !opt.shard.whole(), "cider render");

  // A rig changed in code is checked as a rig file would be: the manifest must read back
  // (a held-out rule naming a camera the rig no longer has was written, then refused on load).
  Rig::from_json(rig.to_json(), rig.source.empty() ? "the rig" : rig.source);
  std::unique_ptr<Scene> scene = Scene::load_gltf(scene_path);
  // Refuses a setup that cannot give a result before anything is written; names poor ones.
  const std::vector<std::string> warnings = preflight(*scene, rig, scene_path);
  for (const std::string& w : warnings) std::fprintf(stderr, "render: warning: %s\n", w.c_str());
  sum.warnings = warnings;
  sum.seconds_load = seconds_since(t_start);

  const std::string hash_hex = capture_config_hash(scene_path, rig);

  std::vector<std::pair<fs::path, json>> shards;  // a merge: the shards' records
  // The finished files of an earlier run (and of the shards)
  FileLedger ledger = prepare_capture_folder(out, hash_hex, opt, shards);
  const bool sharded = !opt.shard.whole();
  fs::create_directories(out / "images");
  fs::create_directories(out / "truth");
  if (rig.ldr.enabled) fs::create_directories(out / "ldr");
  const int n_views = rig.view_count(), per_view = rig.lamps_per_view();
  const int n_cams = int(rig.camera_elevations.size());
  auto view_files = [&](int v) { return view_file_names(rig, v); };

  // A shard writes only its views' files, its share of the calibration session and its own
  // record; what every shard would write (the scene copies, the manifest) is the merge's.
  json manifest, shard_record;
  std::map<int, RayCounts> view_rays;  // the rays of the views shards rendered (also this one, earlier)
  std::vector<int> todo;
  for (int v : views_to_render(opt, n_views))
    if (opt.shard.covers(size_t(v))) todo.push_back(v);
  auto write_shard_record = [&](double seconds) {
    json files = json::object(), mine = ledger.to_json();
    for (int v : todo)
      for (const std::string& n : view_files(v))
        if (mine.contains(n)) files[n] = mine[n];
    for (const auto& [n, rec] : mine.items())  // its share of the calibration session
      if (n.starts_with("calibration/") && !n.starts_with("calibration/scene/")) files[n] = rec;
    json rays = json::object();
    for (int v : todo)
      if (view_rays.count(v)) rays[std::to_string(v)] = rays_json(view_rays[v]);
    shard_record["files"] = files;
    shard_record["view_rays"] = rays;
    shard_record["seconds"] = seconds;
    shard_record["peak_rss_mb"] = peak_memory_mb();
    write_json_atomic(shard_record_path(out, opt.shard).string(), shard_record);
  };
  auto write_manifest = [&] {
    manifest["files"] = ledger.to_json();
    write_json_atomic(manifest_path.string(), manifest);
  };
  if (sharded) {
    fs::create_directories(out / "shards");
    shard_record = {{"format", "cider-render-shard"}, {"software", software_json()}, {"config_hash", hash_hex}, {"shard", opt.shard.to_string()},
                    {"views", todo}};
  } else {
    const std::string scene_file = copy_scene(scene_path, out / "scene", "scene/", ledger);
    manifest = static_manifest(*scene, scene_path, scene_file, rig, hash_hex, warnings);
    write_manifest();
  }
  // A merge counts the shards' finished views as theirs, and their rays and times as the capture's.
  json shard_times = json::array();
  double shards_s = 0;
  for (const auto& [path, r] : shards) {
    const json rays = r.value("view_rays", json::object());
    for (const auto& [v, counts] : rays.items()) view_rays[std::stoi(v)] = rays_from_json(counts);
    if (sharded) continue;
    shard_times.push_back({{"shard", r.value("shard", "")}, {"seconds", r.value("seconds", 0.0)},
                           {"views", r.value("views", json::array()).size()}, {"peak_rss_mb", r.value("peak_rss_mb", 0.0)}});
    shards_s += r.value("seconds", 0.0);
  }

  Integrator integrator(*scene, rig.render);
  Progress line("render", "view", todo.size(), opt.progress);
  json per_view_times = json::array();
  ViewResult res;  // reused across views
  for (size_t vi = 0; vi < todo.size(); ++vi) {
    int v = todo[vi], t = v / n_cams, c = v % n_cams;
    const std::vector<std::string> names = view_files(v);
    const std::string problem = ledger.problem(out, names);
    if (problem.empty()) {
      ++sum.views_skipped;
      if (view_rays.count(v)) {
        sum.rays += view_rays[v];
        if (!sharded) ++sum.views_from_shards;
      }
      continue;
    }
    // A view that was never started says nothing; one with a damaged or unrecorded file says
    // which (a finished view is redone whole: its files share one render).
    bool started = false;
    for (const std::string& n : names) started = started || fs::exists(out / n);
    if (started) {
      std::fprintf(stderr, "render: view %d is rendered again: %s\n", v, problem.c_str());
      sum.views_redone.push_back({v, problem});
    }
    auto t0 = std::chrono::steady_clock::now();
    std::vector<Lamp> lamps = rig.lamps(t);
    auto progress = [&](int done, int total) { line.update(double(vi) + double(done) / total); };
    integrator.render_view(rig.camera(t, c), lamps, uint64_t(v), res, nullptr, progress);
    double render_s = seconds_since(t0);
    auto t1 = std::chrono::steady_clock::now();
    write_view(out, rig, v, res, ledger);
    sum.rays += res.rays;
    view_rays[v] = res.rays;
    // The view counts as finished once its records are on disk.
    if (sharded) write_shard_record(seconds_since(t_start));
    else write_manifest();
    double write_s = seconds_since(t1);
    sum.seconds_render += render_s;
    sum.seconds_write += write_s;
    ++sum.views_rendered;
    sum.images_written += per_view;
    per_view_times.push_back({{"view", v}, {"render_s", render_s}, {"write_s", write_s}});
  }
  line.finish();
  if (sharded) {
    if (opt.calibration && !rig.calibration_scene.empty()) render_calibration(rig, out, opt.progress, ledger, opt.shard);
    sum.seconds_total = seconds_since(t_start);
    write_shard_record(sum.seconds_total);
    sum.manifest_path = shard_record_path(out, opt.shard).string();
    return sum;
  }
  if (rig.ldr.enabled) manifest["chart"] = render_chart(rig, out, ledger);
  if (opt.calibration && !rig.calibration_scene.empty()) {
    auto tc = std::chrono::steady_clock::now();
    manifest["calibration"] = render_calibration(rig, out, opt.progress, ledger);
    for (double a : rig.calibration_turntable_angles)
      manifest["calibration"]["turntable_angles_deg"].push_back(a * 180 / std::numbers::pi);
    manifest["calibration"]["render_s"] = seconds_since(tc);
  }

  bool all_done = true;
  for (int v = 0; v < n_views && all_done; ++v)
    for (const std::string& n : view_files(v)) all_done = all_done && ledger.has(n);
  sum.seconds_total = seconds_since(t_start);
  manifest["status"] = all_done ? "complete" : "incomplete";
  record_timings(manifest, sum, per_view_times);
  if (!shards.empty()) {  // the shards' own wall times: the capture's cost, not the merge's elapsed time
    manifest["timings_s"]["shards"] = shard_times;
    manifest["timings_s"]["shards_s"] = shards_s;
  }
  write_manifest();
  return sum;
}

}  // namespace cider
