#pragma once
// The object: triangle meshes and their materials from a glTF 2.0 file, and the Embree
// scene built over them. Geometry lives in the world (= turntable) frame, +Y up, metres.
#include <embree3/rtcore.h>
#include <glm/glm.hpp>

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "cider/frame.h"
#include "cider/lafortune.h"
#include "cider/material.h"

namespace cider {

struct Mesh {
  std::string name;
  std::vector<glm::vec3> positions;  // world frame
  std::vector<glm::vec3> normals;    // per vertex, unit; empty = flat shading
  std::vector<glm::vec2> uvs;        // TEXCOORD_0; empty = none (uv reads as 0)
  std::vector<glm::vec4> tangents;   // xyz + handedness w; empty = derived
  std::vector<uint32_t> indices;     // 3 per triangle
  int material = 0;
  size_t triangle_count() const { return indices.size() / 3; }
};

// A tangent-space normal map (glTF `normalTexture`): the fine normal detail a scanned mesh
// misses. Texels hold unit tangent-space normals decoded from the image (2 c - 1, x and y
// times `scale`, renormalised); sampled bilinearly in glTF uv (image row 0 at v = 0).
struct NormalMap {
  std::string source;        // the image, for messages
  int width = 0, height = 0;
  std::vector<float> xyz;    // width * height unit vectors, row-major
  double scale = 1.0;
  bool repeat_s = true, repeat_t = true;  // glTF sampler wrap: REPEAT, else CLAMP_TO_EDGE
  // The unit tangent-space normal at uv (bilinear, then renormalised).
  Vec3 sample(const Vec2& uv) const;
};

// Everything the integrator needs about a hit.
struct SurfacePoint {
  Vec3 p;          // world position (barycentric interpolation of the triangle)
  Vec3 ng;         // unit geometric normal, flipped to the side the ray came from
  Frame shading;   // shading frame (interpolated normal and tangent, then the material's
                   // normal map if it has one), same side as ng
  Frame mesh_frame;  // the interpolated frame before the normal map: what a scanner measures
  // A smooth-shaded triangle (vertex normals) stands for the smooth surface its normals
  // describe: a lamp lights the point when above the facet or above that surface's tangent
  // plane (`horizon`, the interpolated normal; = ng for a flat triangle), and shadow rays
  // leave from the point lifted onto it (Hanika 2021, "Hacking the shadow terminator"), not
  // from the facet, which shadows itself near the terminator (docs/decisions.md).
  Vec3 horizon{0.0};
  Vec3 shadow_origin{0.0};
  Vec2 uv{0, 0};
  int surface_id = -1;  // index into Scene::meshes
  int prim_id = -1;     // triangle within the mesh
  const MaterialField* material = nullptr;
};

class Scene {
 public:
  // Loads a .gltf/.glb file. Throws cider::Error naming the file and the problem.
  static std::unique_ptr<Scene> load_gltf(const std::string& path);
  // Builds a scene from meshes already in memory (tests, procedural scenes).
  // `normal_maps` (optional) holds one entry per material (null = none).
  static std::unique_ptr<Scene> from_meshes(std::vector<Mesh> meshes,
                                            std::vector<MaterialField> materials,
                                            const std::string& source = "<memory>",
                                            std::vector<std::shared_ptr<const NormalMap>> normal_maps = {});
  ~Scene();
  Scene(const Scene&) = delete;
  Scene& operator=(const Scene&) = delete;

  const std::vector<Mesh>& meshes() const { return meshes_; }
  const std::vector<MaterialField>& materials() const { return materials_; }
  // The normal map of material i, or null.
  const NormalMap* normal_map(size_t material) const {
    return material < normal_maps_.size() ? normal_maps_[material].get() : nullptr;
  }
  bool has_normal_maps() const;
  const std::string& source() const { return source_; }
  RTCScene embree() const { return scene_; }
  size_t triangle_count() const;
  glm::dvec3 bounds_min() const { return bmin_; }
  glm::dvec3 bounds_max() const { return bmax_; }

  // Surface attributes at an Embree hit. `ray_dir` is the ray's direction (world).
  SurfacePoint surface_point(unsigned geom_id, unsigned prim_id, float bu, float bv,
                             const Vec3& ray_dir) const;

  // Single rays for the measurement stages and tests (the integrator casts through its own
  // counting tracer). `occluded`: is anything hit within (0, tfar)? `intersect`: the closest
  // hit, as a SurfacePoint oriented to the ray.
  bool occluded(const Vec3& org, const Vec3& dir, double tfar) const;
  std::optional<SurfacePoint> intersect(const Vec3& org, const Vec3& dir) const;

  // Robust ray-origin offset for a point on a surface of this scene, in metres: rays leave
  // from p + offset * n on the side they travel to, so they cannot re-hit their own triangle.
  double ray_epsilon() const { return eps_; }

 private:
  Scene() = default;
  void build(const std::string& source);

  std::string source_;
  std::vector<Mesh> meshes_;
  std::vector<MaterialField> materials_;
  std::vector<std::shared_ptr<const NormalMap>> normal_maps_;  // per material, may be null
  std::vector<std::vector<Vec3>> face_tangents_;  // per mesh per triangle, when no TANGENT
  RTCDevice device_ = nullptr;
  RTCScene scene_ = nullptr;
  glm::dvec3 bmin_{0.0}, bmax_{0.0};
  double eps_ = 1e-6;
};

}  // namespace cider
