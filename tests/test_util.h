#pragma once
// Small scene builders and helpers shared by the tests.
#include <unistd.h>

#include <filesystem>
#include <numbers>
#include <random>
#include <sstream>
#include <string>

#include <fstream>
#include <gtest/gtest.h>
#include <mutex>
#include <nlohmann/json.hpp>
#include <vector>

#include "cider/scene.h"

namespace cider::test {

inline constexpr double kPi = std::numbers::pi;

// Square in the plane y = height, side `size`, normal +Y, one material.
inline Mesh plane_mesh(double size, double height = 0.0) {
  Mesh m;
  m.name = "plane";
  float s = float(size / 2), h = float(height);
  m.positions = {{-s, h, -s}, {s, h, -s}, {s, h, s}, {-s, h, s}};
  m.normals = {{0, 1, 0}, {0, 1, 0}, {0, 1, 0}, {0, 1, 0}};
  m.indices = {0, 2, 1, 0, 3, 2};  // counter-clockwise seen from +Y
  return m;
}

// UV sphere with smooth normals.
inline Mesh sphere_mesh(const Vec3& c, double r, int n_theta, int n_phi) {
  Mesh m;
  m.name = "sphere";
  for (int i = 0; i <= n_theta; ++i)
    for (int j = 0; j <= n_phi; ++j) {
      // The seam column repeats column 0 exactly (a watertight mesh: no float crack).
      double th = kPi * i / n_theta, ph = 2 * kPi * (j % n_phi) / n_phi;
      Vec3 n{std::sin(th) * std::cos(ph), std::cos(th), std::sin(th) * std::sin(ph)};
      m.positions.push_back(glm::vec3(c + r * n));
      m.normals.push_back(glm::vec3(n));
    }
  auto id = [&](int i, int j) { return uint32_t(i * (n_phi + 1) + j); };
  for (int i = 0; i < n_theta; ++i)
    for (int j = 0; j < n_phi; ++j) {
      uint32_t a = id(i, j), b = id(i + 1, j), cc = id(i + 1, j + 1), d = id(i, j + 1);
      if (i != 0) m.indices.insert(m.indices.end(), {a, b, d});
      if (i != n_theta - 1) m.indices.insert(m.indices.end(), {b, cc, d});
    }
  return m;
}

// UV sphere with uv = (phi / 2 pi, theta / pi), counter-clockwise seen from outside.
inline Mesh uv_sphere_mesh(const Vec3& c, double r, int n_theta, int n_phi) {
  Mesh m = sphere_mesh(c, r, n_theta, n_phi);
  for (int i = 0; i <= n_theta; ++i)
    for (int j = 0; j <= n_phi; ++j) m.uvs.push_back({float(double(j) / n_phi), float(double(i) / n_theta)});
  // sphere_mesh winds (a, b, d) with theta down and phi around: flip to face outwards.
  for (size_t t = 0; t < m.indices.size(); t += 3) std::swap(m.indices[t + 1], m.indices[t + 2]);
  return m;
}

// Writes meshes as a glTF (+ .bin) with one CIDER_lafortune material per mesh.
inline void write_gltf(const std::filesystem::path& path, const std::vector<Mesh>& meshes,
                       const std::vector<nlohmann::json>& materials) {
  using nlohmann::json;
  std::string bin;
  json views = json::array(), accessors = json::array(), gm = json::array(), nodes = json::array(), mats = json::array();
  auto view = [&](const void* data, size_t bytes, int target) {
    while (bin.size() % 4) bin.push_back(0);
    views.push_back({{"buffer", 0}, {"byteOffset", bin.size()}, {"byteLength", bytes}, {"target", target}});
    bin.append(static_cast<const char*>(data), bytes);
    return int(views.size() - 1);
  };
  for (size_t i = 0; i < meshes.size(); ++i) {
    const Mesh& m = meshes[i];
    glm::vec3 lo(1e30f), hi(-1e30f);
    for (auto& p : m.positions) {
      lo = glm::min(lo, p);
      hi = glm::max(hi, p);
    }
    json attrs;
    accessors.push_back({{"bufferView", view(m.positions.data(), m.positions.size() * 12, 34962)}, {"componentType", 5126},
                         {"count", m.positions.size()}, {"type", "VEC3"}, {"min", {lo.x, lo.y, lo.z}}, {"max", {hi.x, hi.y, hi.z}}});
    attrs["POSITION"] = accessors.size() - 1;
    if (!m.normals.empty()) {
      accessors.push_back({{"bufferView", view(m.normals.data(), m.normals.size() * 12, 34962)}, {"componentType", 5126},
                           {"count", m.normals.size()}, {"type", "VEC3"}});
      attrs["NORMAL"] = accessors.size() - 1;
    }
    if (!m.uvs.empty()) {
      accessors.push_back({{"bufferView", view(m.uvs.data(), m.uvs.size() * 8, 34962)}, {"componentType", 5126},
                           {"count", m.uvs.size()}, {"type", "VEC2"}});
      attrs["TEXCOORD_0"] = accessors.size() - 1;
    }
    accessors.push_back({{"bufferView", view(m.indices.data(), m.indices.size() * 4, 34963)}, {"componentType", 5125},
                         {"count", m.indices.size()}, {"type", "SCALAR"}});
    gm.push_back({{"name", m.name}, {"primitives", {{{"attributes", attrs}, {"indices", accessors.size() - 1}, {"material", i}}}}});
    nodes.push_back({{"mesh", i}});
    // (std::to_string first: GCC 12 warns falsely (-Wrestrict) about "m" + std::string.)
    std::string name = std::to_string(i);
    name.insert(name.begin(), 'm');
    mats.push_back({{"name", name}, {"extensions", {{"CIDER_lafortune", materials[i]}}}});
  }
  json node_ids = json::array();
  for (size_t i = 0; i < nodes.size(); ++i) node_ids.push_back(i);
  std::string bin_name = path.stem().string() + ".bin";
  json g = {{"asset", {{"version", "2.0"}}}, {"extensionsUsed", {"CIDER_lafortune"}}, {"scene", 0},
            {"scenes", {{{"nodes", node_ids}}}}, {"nodes", nodes}, {"meshes", gm}, {"materials", mats},
            {"buffers", {{{"uri", bin_name}, {"byteLength", bin.size()}}}}, {"bufferViews", views}, {"accessors", accessors}};
  std::ofstream(path) << g.dump();
  std::ofstream(path.parent_path() / bin_name, std::ios::binary) << bin;
}

inline std::unique_ptr<Scene> single_mesh_scene(Mesh m, const MaterialField& mat) {
  m.material = 0;
  std::vector<Mesh> meshes;
  meshes.push_back(std::move(m));
  return Scene::from_meshes(std::move(meshes), {mat});
}

// The bundled default rig as JSON, for tests that derive smaller rigs from it. Rigs made from
// it should be built with source "scenes/rig_default.json" so the calibration cube resolves.
inline nlohmann::json default_rig_json() {
  std::ifstream f("scenes/rig_default.json");
  return nlohmann::json::parse(f);
}

// A rig that renders in about a second: 2 turntable steps x 2 cameras (width x height pixels,
// the default field of view), 3 lamps, one held-out view, 1 spp.
inline nlohmann::json tiny_rig_json(int width, int height) {
  nlohmann::json j = default_rig_json();
  const double f = 106.25 * width / 40.0;
  j["turntable"]["angles_deg"] = {0, 90};
  j["cameras"]["elevations_deg"] = {20, 50};
  j["cameras"]["intrinsics"] = {{"width", width}, {"height", height}, {"fx", f}, {"fy", f},
                                {"cx", (width - 1) / 2.0}, {"cy", (height - 1) / 2.0}};
  j["lamps"]["arm_angles_deg"] = {45};
  j["lamps"]["elevations_deg"] = {10, 40, 70};
  j["held_out"] = {{{"turntable", 1}, {"camera", 1}}};
  j["render"]["spp"] = 1;
  return j;
}

// A small rig for end-to-end tests: 3 turntable steps, 3 cameras (128 x 96), 10 lamps, one
// held-out view, 4 spp, no calibration session (true cameras).
inline nlohmann::json small_rig_json() {
  nlohmann::json j = default_rig_json();
  j.erase("calibration_target");
  j["turntable"]["angles_deg"] = {0, 120, 240};
  j["cameras"]["elevations_deg"] = {10, 40, 70};
  j["cameras"]["intrinsics"] = {{"width", 128}, {"height", 96}, {"fx", 700}, {"fy", 700}, {"cx", 63.5}, {"cy", 47.5}};
  j["lamps"]["arm_angles_deg"] = {45, 225};
  j["lamps"]["elevations_deg"] = {5, 25, 45, 65, 85};
  j["held_out"] = {{{"turntable", 2}, {"camera", 1}}};
  j["render"]["spp"] = 4;
  return j;
}

// Every folder temp_dir made, removed when the test program ends with every test passed
// (a failing run keeps them for inspection).
struct TempDirs : ::testing::Environment {
  static std::vector<std::filesystem::path>& list() {
    static std::vector<std::filesystem::path> dirs;
    return dirs;
  }
  static std::mutex& lock() {
    static std::mutex m;
    return m;
  }
  void TearDown() override {
    if (!::testing::UnitTest::GetInstance()->Passed()) return;
    std::lock_guard<std::mutex> g(lock());
    for (const auto& d : list()) std::filesystem::remove_all(d);
  }
};
inline ::testing::Environment* const kTempDirs = ::testing::AddGlobalTestEnvironment(new TempDirs);

inline std::filesystem::path temp_dir(const std::string& name) {
  auto p = std::filesystem::temp_directory_path() / ("cider_test_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(p);
  std::filesystem::create_directories(p);
  std::lock_guard<std::mutex> g(TempDirs::lock());
  TempDirs::list().push_back(p);
  return p;
}

// texels.csv (a fit's rows) without the per-texel seconds, the one field that differs between
// runs: rows end "seconds,termination,\"message\""; the header is kept.
inline std::string without_seconds(const std::string& csv) {
  std::string out;
  std::istringstream in(csv);
  for (std::string line; std::getline(in, line);) {
    const size_t q = line.rfind(",\"");
    if (q == std::string::npos || q == 0) {
      out += line + "\n";
      continue;
    }
    const size_t termination = line.rfind(',', q - 1), seconds = line.rfind(',', termination - 1);
    out += line.substr(0, seconds) + line.substr(termination) + "\n";
  }
  return out;
}

inline Vec3 random_hemisphere(std::mt19937_64& g) {
  std::uniform_real_distribution<double> U(0, 1);
  double z = U(g), phi = 2 * kPi * U(g), s = std::sqrt(std::max(0.0, 1 - z * z));
  return {s * std::cos(phi), s * std::sin(phi), z};
}

}  // namespace cider::test
