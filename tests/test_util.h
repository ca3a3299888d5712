#pragma once
// Small scene builders and helpers shared by the tests.
#include <unistd.h>

#include <filesystem>
#include <numbers>
#include <random>
#include <string>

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
      double th = kPi * i / n_theta, ph = 2 * kPi * j / n_phi;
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

inline std::unique_ptr<Scene> single_mesh_scene(Mesh m, const MaterialField& mat) {
  m.material = 0;
  std::vector<Mesh> meshes;
  meshes.push_back(std::move(m));
  return Scene::from_meshes(std::move(meshes), {mat});
}

inline std::filesystem::path temp_dir(const std::string& name) {
  auto p = std::filesystem::temp_directory_path() / ("cider_test_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(p);
  std::filesystem::create_directories(p);
  return p;
}

inline Vec3 random_hemisphere(std::mt19937_64& g) {
  std::uniform_real_distribution<double> U(0, 1);
  double z = U(g), phi = 2 * kPi * U(g), s = std::sqrt(std::max(0.0, 1 - z * z));
  return {s * std::cos(phi), s * std::sin(phi), z};
}

}  // namespace cider::test
