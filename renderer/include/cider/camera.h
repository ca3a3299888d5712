#pragma once
// Pinhole camera in OpenCV's convention: camera axes x right, y down, z forward;
// extrinsics map world to camera, x_cam = R x_world + t; pixel coordinates put the centre
// of pixel (i, j) at (i, j), so pixel (i, j) covers [i - 0.5, i + 0.5) x [j - 0.5, j + 0.5)
// and u = fx x/z + cx, v = fy y/z + cy. An image of width W has its centre at (W-1)/2.
#include <optional>

#include "cider/frame.h"

namespace cider {

struct Intrinsics {
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
};

struct PinholeCamera {
  Intrinsics K;
  glm::dmat3 R{1.0};  // world -> camera rotation (rows are the camera axes in world)
  Vec3 t{0.0};

  Vec3 center() const { return -glm::transpose(R) * t; }
  // Unit direction (world) of the ray through continuous pixel coordinates (px, py).
  Vec3 ray_direction(double px, double py) const;
  // Pixel coordinates of a world point; nullopt when it is behind the camera.
  std::optional<Vec2> project(const Vec3& X) const;
  // z of a world point in the camera frame (OpenCV depth).
  double depth_z(const Vec3& X) const { return (R * X + t).z; }

  // Camera at `eye` looking at `target`; `up` is the world up (+Y): y_cam points away from it.
  static PinholeCamera look_at(const Intrinsics& K, const Vec3& eye, const Vec3& target,
                               const Vec3& up = Vec3(0, 1, 0));
};

}  // namespace cider
