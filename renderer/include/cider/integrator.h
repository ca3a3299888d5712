#pragma once
// The rig path tracer. One call renders one view (a fixed camera over the fixed object)
// under a list of lamps, one image per lamp: the camera rays and their primary hits are
// computed once per pixel sample and shaded under every lamp, since neither the camera nor
// the geometry changes while the rig switches lamps.
//
// Estimator (pbrt-v4 style): at every path vertex, next-event estimation to the lit lamp
// with a shadow ray; a lamp with a radius is a sphere of uniform radiance I / (pi r^2)
// (so its radiant intensity is I in every direction) sampled by the cone it subtends,
// combined with BRDF sampling by the power heuristic. Paths continue by BRDF sampling up to
// max_depth surface interactions (1 = direct lighting only), with Russian roulette from
// rr_start_depth on. Lamps are emitters only: they do not occlude or reflect.
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <vector>

#include "cider/camera.h"
#include "cider/scene.h"

namespace cider {

struct RenderSettings {
  int spp = 4;              // camera samples per pixel (stratified jitter when a square)
  int max_depth = 1;        // surface interactions per path; 1 = direct lighting only
  int rr_start_depth = 3;   // Russian roulette from this depth on
  uint64_t seed = 1;
  int tile_size = 16;
  bool ground_truth = true;  // also trace the pixel-centre rays of the truth layers
};

// Camera sample s of a pixel whose prefix is hash_ids({seed, view key, y * width + x}): its
// offset (jx, jy) in [0, 1)^2 inside the pixel's box (jittered, stratified when spp is a
// square) and its path prefix hash_ids({seed, view key, pixel, s}), whose stream 0 drew it.
struct CameraSample {
  double jx = 0, jy = 0;
  uint64_t prefix = 0;
};
CameraSample camera_sample(uint64_t pixel_prefix, int s, int spp);

struct Lamp {
  Vec3 position{0.0};
  double intensity = 1.0;  // radiant intensity, W/sr (isotropic)
  double radius = 0.0;     // 0 = point lamp
};

// Linear float RGB image, row-major, interleaved.
struct Image {
  int width = 0, height = 0;
  std::vector<float> rgb;
  Image() = default;
  Image(int w, int h) : width(w), height(h), rgb(size_t(w) * h * 3, 0.0f) {}
};

// Ground truth of one view from the ray through each pixel centre.
struct GroundTruth {
  int width = 0, height = 0;
  std::vector<float> z;         // camera-space z (OpenCV depth), 0 on background
  std::vector<float> distance;  // distance along the ray from the camera centre, 0 on background
  std::vector<float> position;  // world xyz
  std::vector<float> normal;    // world-frame unit shading normal, facing the camera
  std::vector<float> mask;      // 1 object, 0 background
  std::vector<float> surface_id, prim_id;  // -1 on background
  std::vector<float> uv;        // TEXCOORD_0
};

struct RayCounts {
  uint64_t camera = 0, shadow = 0, bounce = 0, ground_truth = 0;
  // Camera rays a per-image renderer would have traced again for every further lamp.
  uint64_t camera_saved = 0;
  uint64_t subsurface = 0;  // random-walk rays inside plastics
  uint64_t walks = 0;       // random walks (one per plastic primary hit sample)
  uint64_t walks_lost = 0, walks_truncated = 0;  // walks that slipped out of the mesh / hit the event cap
  uint64_t total() const { return camera + shadow + bounce + ground_truth + subsurface; }
  RayCounts& operator+=(const RayCounts& o);
};

// Every ray the renderer casts, in the order it casts them, per tile (for benchmarks).
struct RecordedRay {
  float org[3], dir[3], tnear, tfar;
  bool occlusion;     // an occlusion query rather than a closest hit
  bool stream_start;  // the first ray of one Embree call (the renderer casts streams, rtcIntersect1M)
};
struct RayLog {
  std::vector<std::vector<RecordedRay>> tiles;
  uint64_t size() const {
    uint64_t n = 0;
    for (const auto& t : tiles) n += t.size();
    return n;
  }
};

struct ViewResult {
  std::vector<Image> images;  // one per lamp
  GroundTruth truth;
  RayCounts rays;
};

// Replaces the scene's reflectance at every hit: the evaluation stage re-renders the rig
// with fitted texel maps this way, through the same estimator as the capture. `brdf` and
// `shading` arrive holding the scene's material and frame; an override may change either.
class ReflectanceOverride {
 public:
  virtual ~ReflectanceOverride() = default;
  virtual void shade(const SurfacePoint& sp, Reflectance& brdf, Frame& shading) const = 0;
};

class Integrator {
 public:
  // `override` (optional, not owned) must outlive the integrator.
  Integrator(const Scene& scene, RenderSettings settings, const ReflectanceOverride* override = nullptr);
  // Several reflectances (all overrides, not owned) rendered by render_views from the same
  // camera rays and, for direct light from point lamps, the same shadow rays: each image is
  // bit-identical to a separate Integrator's, at the cost of one geometry pass.
  Integrator(const Scene& scene, RenderSettings settings, std::vector<const ReflectanceOverride*> overrides);
  ~Integrator();

  // `view_key` separates the random streams of different views (e.g. the view index).
  // `progress` (optional) is called with the number of finished tiles.
  ViewResult render_view(const PinholeCamera& camera, std::span<const Lamp> lamps, uint64_t view_key,
                         RayLog* log = nullptr,
                         const std::function<void(int done, int total)>& progress = {}) const;

  // The same, writing into `out` and reusing its buffers (no per-view allocation when the
  // caller renders many views of one size).
  void render_view(const PinholeCamera& camera, std::span<const Lamp> lamps, uint64_t view_key, ViewResult& out,
                   RayLog* log = nullptr, const std::function<void(int done, int total)>& progress = {}) const;

  // One result per reflectance of the constructor (outs[0] also receives the ray counts,
  // which count each shared ray once, and the ground truth layers).
  void render_views(const PinholeCamera& camera, std::span<const Lamp> lamps, uint64_t view_key,
                    std::span<ViewResult* const> outs, RayLog* log = nullptr,
                    const std::function<void(int done, int total)>& progress = {}) const;

  const RenderSettings& settings() const { return settings_; }

 private:
  const Scene& scene_;
  RenderSettings settings_;
  std::vector<const ReflectanceOverride*> overrides_;
  bool scene_has_plastic_ = false;
  // Per-thread tile buffers kept across views (no allocation or page faults per tile).
  struct Scratch;
  std::unique_ptr<Scratch> scratch_;
};

// Replays a RayLog through Embree with no shading, tile-parallel like the renderer: one
// call per ray (rtcIntersect1 / rtcOccluded1), or in the renderer's streams.
// Returns how many of the rays hit (closest-hit) or were blocked (occlusion rays).
enum class ReplayCalls { one_per_ray, renderer_streams };
uint64_t replay_rays(const Scene& scene, const RayLog& log, ReplayCalls calls);

}  // namespace cider
