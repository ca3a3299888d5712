#include "cider/creases.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <map>
#include <numbers>
#include <unordered_map>

namespace cider {
namespace {

struct CreaseEdge {
  Vec3 a, b;
  double jump_deg;
};

// A vertex position's identity: its float bits (duplicated vertices copy them exactly), -0
// made +0 (the same point).
using PositionKey = std::array<uint32_t, 3>;
PositionKey key_of(const glm::vec3& p) {
  const glm::vec3 q = p + glm::vec3(0.0f);
  PositionKey k;
  std::memcpy(k.data(), &q, sizeof k);
  return k;
}

double angle_deg(const Vec3& a, const Vec3& b) {
  return std::acos(std::clamp(glm::dot(a, b), -1.0, 1.0)) * 180 / std::numbers::pi;
}

// The mesh's edges whose two triangles disagree on the shading normal at either end.
std::vector<CreaseEdge> crease_edges(const Mesh& m) {
  const size_t T = m.triangle_count();
  // The shading normal triangle t gives its corner c: the vertex normal, or (flat shading)
  // the face normal; nullopt for a degenerate flat triangle.
  auto normal_at = [&](size_t t, int c, Vec3& n) {
    if (!m.normals.empty()) {
      n = glm::normalize(Vec3(m.normals[m.indices[3 * t + size_t(c)]]));
      return true;
    }
    const Vec3 p0(m.positions[m.indices[3 * t]]), p1(m.positions[m.indices[3 * t + 1]]),
        p2(m.positions[m.indices[3 * t + 2]]);
    const Vec3 cr = glm::cross(p1 - p0, p2 - p0);
    if (!(glm::length(cr) > 0)) return false;
    n = glm::normalize(cr);
    return true;
  };
  struct Side {
    size_t tri;
    int corner_a, corner_b;  // the triangle's corners at the edge's lower and higher key
  };
  std::map<std::pair<PositionKey, PositionKey>, std::vector<Side>> edges;
  for (size_t t = 0; t < T; ++t)
    for (int c = 0; c < 3; ++c) {
      const int d = (c + 1) % 3;
      PositionKey ka = key_of(m.positions[m.indices[3 * t + size_t(c)]]), kb = key_of(m.positions[m.indices[3 * t + size_t(d)]]);
      if (ka == kb) continue;
      if (kb < ka) edges[{kb, ka}].push_back({t, d, c});
      else edges[{ka, kb}].push_back({t, c, d});
    }
  std::vector<CreaseEdge> out;
  for (const auto& [ends, sides] : edges) {
    if (sides.size() < 2) continue;  // a boundary edge
    double jump = 0;
    Vec3 na0, nb0, na, nb;
    if (!normal_at(sides[0].tri, sides[0].corner_a, na0) || !normal_at(sides[0].tri, sides[0].corner_b, nb0)) continue;
    for (size_t s = 1; s < sides.size(); ++s) {
      if (!normal_at(sides[s].tri, sides[s].corner_a, na) || !normal_at(sides[s].tri, sides[s].corner_b, nb)) continue;
      jump = std::max({jump, angle_deg(na0, na), angle_deg(nb0, nb)});
    }
    if (jump > 1e-3) {
      const size_t t = sides[0].tri;
      out.push_back({Vec3(m.positions[m.indices[3 * t + size_t(sides[0].corner_a)]]),
                     Vec3(m.positions[m.indices[3 * t + size_t(sides[0].corner_b)]]), jump});
    }
  }
  return out;
}

double distance_to_segment(const Vec3& p, const Vec3& a, const Vec3& b) {
  const Vec3 ab = b - a;
  const double l2 = glm::dot(ab, ab);
  const double s = l2 > 0 ? std::clamp(glm::dot(p - a, ab) / l2, 0.0, 1.0) : 0.0;
  return glm::length(p - (a + s * ab));
}

}  // namespace

std::vector<double> normal_jumps(const Scene& scene, const std::vector<Texel>& texels, double radius) {
  std::vector<double> out(texels.size(), 0.0);
  if (!(radius > 0)) return out;
  const auto& meshes = scene.meshes();
  // Per mesh, its crease edges in a uniform grid of cells `radius` wide: an edge is listed in
  // every cell its bounding box, grown by radius, touches.
  auto cell_of = [&](const Vec3& p) {
    return std::array<int64_t, 3>{int64_t(std::floor(p.x / radius)), int64_t(std::floor(p.y / radius)),
                                  int64_t(std::floor(p.z / radius))};
  };
  auto hash = [](const std::array<int64_t, 3>& c) {
    return uint64_t(c[0]) * 73856093ull ^ uint64_t(c[1]) * 19349663ull ^ uint64_t(c[2]) * 83492791ull;
  };
  for (size_t g = 0; g < meshes.size(); ++g) {
    const std::vector<CreaseEdge> edges = crease_edges(meshes[g]);
    if (edges.empty()) continue;
    std::unordered_map<uint64_t, std::vector<uint32_t>> grid;
    for (size_t e = 0; e < edges.size(); ++e) {
      const Vec3 lo = glm::min(edges[e].a, edges[e].b) - Vec3(radius), hi = glm::max(edges[e].a, edges[e].b) + Vec3(radius);
      const auto c0 = cell_of(lo), c1 = cell_of(hi);
      for (int64_t x = c0[0]; x <= c1[0]; ++x)
        for (int64_t y = c0[1]; y <= c1[1]; ++y)
          for (int64_t z = c0[2]; z <= c1[2]; ++z) grid[hash({x, y, z})].push_back(uint32_t(e));
    }
    for (size_t i = 0; i < texels.size(); ++i) {
      if (texels[i].surface_id != int(g)) continue;
      const auto it = grid.find(hash(cell_of(texels[i].position)));
      if (it == grid.end()) continue;
      for (uint32_t e : it->second)
        if (distance_to_segment(texels[i].position, edges[e].a, edges[e].b) <= radius)
          out[i] = std::max(out[i], edges[e].jump_deg);
    }
  }
  return out;
}

}  // namespace cider
