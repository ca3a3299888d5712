#include "cider/camera.h"

namespace cider {

Vec3 PinholeCamera::ray_direction(double px, double py) const {
  Vec3 d_cam{(px - K.cx) / K.fx, (py - K.cy) / K.fy, 1.0};
  return glm::normalize(glm::transpose(R) * d_cam);
}

std::optional<Vec2> PinholeCamera::project(const Vec3& X) const {
  Vec3 x = R * X + t;
  if (!(x.z > 0)) return std::nullopt;
  return Vec2{K.fx * x.x / x.z + K.cx, K.fy * x.y / x.z + K.cy};
}

PinholeCamera PinholeCamera::look_at(const Intrinsics& K, const Vec3& eye, const Vec3& target, const Vec3& up) {
  Vec3 z = glm::normalize(target - eye);
  Vec3 x = glm::cross(z, up);
  if (glm::length(x) < 1e-9) x = glm::cross(z, Vec3(0, 0, 1));  // looking straight up/down
  x = glm::normalize(x);
  Vec3 y = glm::cross(z, x);
  PinholeCamera c;
  c.K = K;
  // glm is column-major: R[col][row]. Rows of R are x, y, z.
  c.R = glm::transpose(glm::dmat3(x, y, z));
  c.t = -(c.R * eye);
  return c;
}

}  // namespace cider
