#pragma once
// `cider bench render`: the renderer's ray rate against raw Embree casts of the very same
// rays in the same order (recorded, then replayed with no shading: one call per ray, and in
// the renderer's streams), measured in one run.
#include <ostream>
#include <string>
#include <vector>

#include "cider/rig.h"

namespace cider {

struct RenderBenchResult {
  int views = 0, images = 0;
  uint64_t rays = 0, camera_rays_saved = 0;
  // The replays: one Embree call per ray, and the renderer's streams (rtcIntersect1M).
  double render_s = 0, replay_s = 0, replay_streams_s = 0, unshared_s = 0;
  int unshared_images = 0;
  double renderer_mrays() const { return rays / render_s * 1e-6; }
  double raw_mrays() const { return rays / replay_s * 1e-6; }
  double raw_streams_mrays() const { return rays / replay_streams_s * 1e-6; }
};

// Renders `views` (indices) of the rig with the scene, `repeats` times each, keeping the best
// time of each phase (the machine is shared). Also renders `unshared_lamps` lamps of the first view
// one image at a time, as a renderer that does not share primary hits would.
RenderBenchResult bench_render(const std::string& scene_path, const Rig& rig, const std::vector<int>& views,
                               int repeats, int unshared_lamps);
void print_render_bench(std::ostream& os, const RenderBenchResult& r, const Rig& rig, int threads);

// What one scene's capture costs at the rig's settings: the same views rendered (best of
// `repeats`), for a side-by-side comparison of materials (e.g. plastic against ceramic).
// Its Monte Carlo noise: the views rendered again with the next seed, the rms difference of
// the two over the pixels either lit, / sqrt 2, relative to their mean (what one image at these
// settings carries); time x noise^2 is the cost of a given noise level.
struct SceneCost {
  std::string scene;
  int images = 0;
  double seconds = 0;
  uint64_t rays = 0, subsurface_rays = 0, walks = 0, walks_lost = 0;
  double relative_noise = 0;
};
SceneCost scene_cost(const std::string& scene_path, const Rig& rig, const std::vector<int>& views, int repeats);
// Rows relative to the first scene.
void print_scene_costs(std::ostream& os, const std::vector<SceneCost>& costs, const Rig& rig, int threads);

}  // namespace cider
