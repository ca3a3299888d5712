#pragma once
// Small scene builders and helpers shared by the tests.
#include <unistd.h>

#include <filesystem>
#include <numbers>
#include <optional>
#include <random>
#include <sstream>
#include <string>

#include <fstream>
#include <gtest/gtest.h>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <vector>

#include "cider/files.h"
#include "cider/scene.h"

namespace cider::test {

inline constexpr double kPi = std::numbers::pi;

// Records a file a test wrote into a capture after its render (`record`: what the writer
// returned) in the manifest, as the render records its own: the readers then check the
// file's contents, not its record.
inline void record_capture_file(const std::filesystem::path& capture, const std::string& relative, const FileRecord& record) {
  const std::filesystem::path mp = capture / "manifest.json";
  nlohmann::json m = nlohmann::json::parse(read_file(mp.string()));
  m["files"][relative] = record.to_json();
  std::ofstream(mp) << m.dump(2);
}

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

// Every file under `dir` (relative path -> bytes), except those under the `skip` folders.
inline std::map<std::string, std::string> folder_contents(const std::filesystem::path& dir,
                                                          const std::vector<std::string>& skip = {}) {
  std::map<std::string, std::string> files;
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir)) {
    if (!e.is_regular_file()) continue;
    const std::string rel = std::filesystem::relative(e.path(), dir).generic_string();
    bool skipped = false;
    for (const std::string& s : skip) skipped = skipped || rel.starts_with(s + "/");
    if (skipped) continue;
    std::ifstream in(e.path(), std::ios::binary);
    files[rel] = std::string(std::istreambuf_iterator<char>(in), {});
  }
  return files;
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

inline Vec3 dir(double theta, double phi) {
  return {std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi), std::cos(theta)};
}

// Integrates g over the sphere in a frame around `axis`, with polar steps that crowd near
// the axis (theta = pi t^2) so sharp lobes around it are resolved.
template <class G>
double sphere_integral(const Vec3& axis, G&& g, int n_theta = 3000, int n_phi = 360) {
  Frame f = Frame::from_normal(axis);
  double sum = 0;
  for (int i = 0; i < n_theta; ++i) {
    double t0 = double(i) / n_theta, t1 = double(i + 1) / n_theta, tm = 0.5 * (t0 + t1);
    double theta = kPi * tm * tm, dtheta = kPi * (t1 * t1 - t0 * t0);
    double ring = 0;
    for (int j = 0; j < n_phi; ++j) ring += g(f.to_world(dir(theta, 2 * kPi * (j + 0.5) / n_phi)));
    sum += ring * std::sin(theta) * dtheta * (2 * kPi / n_phi);
  }
  return sum;
}

// Chi-square test of a BRDF's sampled directions against its density (as pbrt and Mitsuba
// do): bins in frame f (around the lobe's axis), expected counts by quadrature of pdf(w)
// over each bin; draws that fall below the horizon (sample returns nullopt) go to one extra
// bin. Bins expecting under 5 are pooled; `unexpected` counts draws in a pool that expects
// none. critical: the Wilson-Hilferty quantile at significance 1e-4.
struct ChiSquare {
  double chi2 = 0, critical = 0, unexpected = 0;
  int dof = 0;
};
template <class Pdf, class Sample>
ChiSquare sampling_chi_square(const Frame& f, Pdf&& pdf, Sample&& sample, int N = 1'000'000, uint64_t seed = 11) {
  const int NT = 24, NP = 32;
  auto theta_of = [](double t) { return kPi * t * t; };
  std::vector<double> expected(NT * NP + 1, 0.0), observed(NT * NP + 1, 0.0);
  double upper_mass = 0;
  for (int i = 0; i < NT; ++i)
    for (int j = 0; j < NP; ++j) {
      const int S = 12;
      double sum = 0;
      for (int a = 0; a < S; ++a)
        for (int c = 0; c < S; ++c) {
          double t0 = (i + double(a) / S) / NT, t1 = (i + double(a + 1) / S) / NT, tm = 0.5 * (t0 + t1);
          double th = theta_of(tm), dth = theta_of(t1) - theta_of(t0);
          double ph = 2 * kPi * (j + (c + 0.5) / S) / NP, dph = 2 * kPi / (NP * S);
          Vec3 w = f.to_world(dir(th, ph));
          if (w.z > 0) sum += pdf(w) * std::sin(th) * dth * dph;
        }
      expected[i * NP + j] = sum * N;
      upper_mass += sum;
    }
  expected[NT * NP] = (1.0 - upper_mass) * N;
  std::mt19937_64 g(seed);
  std::uniform_real_distribution<double> U(0, 1);
  for (int k = 0; k < N; ++k) {
    const double u0 = U(g), u1 = U(g), u2 = U(g);
    const std::optional<Vec3> wi = sample(u0, u1, u2);
    if (!wi) {
      observed[NT * NP] += 1;
      continue;
    }
    Vec3 l = f.to_local(*wi);
    double th = std::acos(std::clamp(l.z, -1.0, 1.0));
    double ph = std::atan2(l.y, l.x);
    if (ph < 0) ph += 2 * kPi;
    int i = std::min(NT - 1, int(std::sqrt(th / kPi) * NT)), j = std::min(NP - 1, int(ph / (2 * kPi) * NP));
    observed[i * NP + j] += 1;
  }
  ChiSquare r;
  double pool_e = 0, pool_o = 0;
  r.dof = -1;
  for (size_t k = 0; k < expected.size(); ++k) {
    if (expected[k] < 5) {
      pool_e += expected[k];
      pool_o += observed[k];
      continue;
    }
    r.chi2 += (observed[k] - expected[k]) * (observed[k] - expected[k]) / expected[k];
    ++r.dof;
  }
  if (pool_e >= 5) {
    r.chi2 += (pool_o - pool_e) * (pool_o - pool_e) / pool_e;
    ++r.dof;
  } else {
    r.unexpected = pool_o;
  }
  const double dof = r.dof, z = 3.719;
  r.critical = dof * std::pow(1 - 2 / (9 * dof) + z * std::sqrt(2 / (9 * dof)), 3);
  return r;
}

// Mean and standard error of N draws of weight(u0, u1, u2) (e.g. f cos / pdf of a BRDF
// sample, whose mean is the directional albedo).
struct Estimate {
  double mean = 0, sigma = 0;
};
template <class Weight>
Estimate sampled_albedo(int N, uint64_t seed, Weight&& weight) {
  std::mt19937_64 g(seed);
  std::uniform_real_distribution<double> U(0, 1);
  double sum = 0, sum2 = 0;
  for (int k = 0; k < N; ++k) {
    const double u0 = U(g), u1 = U(g), u2 = U(g);
    const double w = weight(u0, u1, u2);
    sum += w;
    sum2 += w * w;
  }
  const double mean = sum / N;
  return {mean, std::sqrt(std::max(0.0, sum2 / N - mean * mean) / N)};
}

inline Vec3 random_hemisphere(std::mt19937_64& g) {
  std::uniform_real_distribution<double> U(0, 1);
  double z = U(g), phi = 2 * kPi * U(g), s = std::sqrt(std::max(0.0, 1 - z * z));
  return {s * std::cos(phi), s * std::sin(phi), z};
}

}  // namespace cider::test
