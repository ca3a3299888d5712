#pragma once
// Orthonormal shading frames. The BRDF is defined in the local frame (x = tangent,
// y = bitangent, z = normal); the renderer and the resampler must build frames the same
// way, which is why this is the one place that does it.
#include <glm/glm.hpp>
#include <cmath>

namespace cider {

using Vec3 = glm::dvec3;
using Vec2 = glm::dvec2;

struct Frame {
  Vec3 t{1, 0, 0}, b{0, 1, 0}, n{0, 0, 1};

  Vec3 to_local(const Vec3& v) const { return {glm::dot(v, t), glm::dot(v, b), glm::dot(v, n)}; }
  Vec3 to_world(const Vec3& v) const { return v.x * t + v.y * b + v.z * n; }

  // Frame around n alone (Duff et al. 2017, "Building an orthonormal basis, revisited").
  static Frame from_normal(const Vec3& n) {
    double sign = std::copysign(1.0, n.z);
    double a = -1.0 / (sign + n.z);
    double bb = n.x * n.y * a;
    Frame f;
    f.n = n;
    f.t = {1.0 + sign * n.x * n.x * a, sign * bb, -sign * n.x};
    f.b = {bb, sign + n.y * n.y * a, -n.y};
    return f;
  }

  // Frame from a normal and a tangent hint (e.g. glTF TANGENT or dP/du): Gram-Schmidt,
  // falling back to from_normal when the hint is (nearly) parallel to n or missing.
  // handedness < 0 flips the bitangent (glTF tangent.w).
  static Frame from_normal_tangent(const Vec3& n, const Vec3& tangent_hint, double handedness = 1.0) {
    Vec3 t = tangent_hint - n * glm::dot(n, tangent_hint);
    double len2 = glm::dot(t, t);
    if (!(len2 > 1e-12)) return from_normal(n);
    Frame f;
    f.n = n;
    f.t = t / std::sqrt(len2);
    f.b = glm::cross(n, f.t) * (handedness < 0 ? -1.0 : 1.0);
    return f;
  }
};

}  // namespace cider
