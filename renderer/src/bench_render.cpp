#include "cider/bench_render.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <string>

#include "cider/files.h"
#include "cider/integrator.h"
#include "cider/isa.h"

namespace cider {
namespace {
template <class F>
double best_time(int repeats, F&& f) {
  double best = 1e300;
  for (int r = 0; r < repeats; ++r) {
    auto t0 = std::chrono::steady_clock::now();
    f();
    best = std::min(best, seconds_since(t0));
  }
  return best;
}
}  // namespace

RenderBenchResult bench_render(const std::string& scene_path, const Rig& rig, const std::vector<int>& views,
                               int repeats, int unshared_lamps) {
  auto scene = Scene::load_gltf(scene_path);
  Integrator integ(*scene, rig.render);
  int n_cams = int(rig.camera_elevations.size());
  RenderBenchResult out;
  for (int v : views) {
    int t = v / n_cams, c = v % n_cams;
    PinholeCamera cam = rig.camera(t, c);
    std::vector<Lamp> lamps = rig.lamps(t);
    RayLog log;
    ViewResult logged = integ.render_view(cam, lamps, uint64_t(v), &log);
    ViewResult reused;  // buffers reused across repeats, as in a capture
    out.render_s += best_time(repeats, [&] { integ.render_view(cam, lamps, uint64_t(v), reused); });
    uint64_t answered[2] = {};
    out.replay_s += best_time(repeats, [&] { answered[0] = replay_rays(*scene, log, ReplayCalls::one_per_ray); });
    out.replay_streams_s +=
        best_time(repeats, [&] { answered[1] = replay_rays(*scene, log, ReplayCalls::renderer_streams); });
    if (answered[0] != answered[1])  // both replays cast the same rays: a mismatch is an Embree misuse
      throw std::runtime_error("bench render: the streamed replay answered " + std::to_string(answered[1]) +
                               " rays as hits, the one-call-per-ray replay " + std::to_string(answered[0]));
    out.rays += log.size();
    out.camera_rays_saved += logged.rays.camera_saved;
    out.images += int(lamps.size());
    ++out.views;
    if (v == views.front() && unshared_lamps > 0) {
      int n = std::min<int>(unshared_lamps, int(lamps.size()));
      // A renderer without sharing re-casts the camera rays per image; the truth layers
      // would still be made once per view, so they are left out of this timing.
      RenderSettings per_image = rig.render;
      per_image.ground_truth = false;
      Integrator single(*scene, per_image);
      out.unshared_s = best_time(repeats, [&] {
        for (int l = 0; l < n; ++l) single.render_view(cam, std::span<const Lamp>(&lamps[l], 1), uint64_t(v), reused);
      });
      out.unshared_images = n;
    }
  }
  return out;
}

void print_render_bench(std::ostream& os, const RenderBenchResult& r, const Rig& rig, int threads) {
  char buf[512];
  double shared_img_s = r.images / r.render_s;
  os << "# cider bench render: " << r.views << " views x " << rig.lamps_per_view() << " lamps, "
     << rig.intrinsics.width << "x" << rig.intrinsics.height << ", spp " << rig.render.spp << ", max_depth "
     << rig.render.max_depth << ", threads " << threads << ", kernels " << to_string(kernel_isa()) << "\n";
  os << "| measure | value |\n|---|---|\n";
  std::snprintf(buf, sizeof buf,
                "| rays cast (camera + shadow + bounce + truth) | %llu |\n"
                "| renderer: time, Mrays/s | %.3f s, %.2f |\n"
                "| raw Embree replay of the same rays, same order, one call per ray: time, Mrays/s | %.3f s, %.2f |\n"
                "| **ratio renderer / raw** | **%.3f** |\n"
                "| raw Embree replay in the renderer's streams (rtcIntersect1M): time, Mrays/s | %.3f s, %.2f |\n"
                "| ratio renderer / raw streams (the renderer's time in Embree) | %.3f |\n"
                "| images per second (primary hits shared across lamps) | %.1f |\n",
                (unsigned long long)r.rays, r.render_s, r.renderer_mrays(), r.replay_s, r.raw_mrays(),
                r.renderer_mrays() / r.raw_mrays(), r.replay_streams_s, r.raw_streams_mrays(),
                r.renderer_mrays() / r.raw_streams_mrays(), shared_img_s);
  os << buf;
  if (r.unshared_images > 0) {
    double unshared_img_s = r.unshared_images / r.unshared_s;
    std::snprintf(buf, sizeof buf,
                  "| images per second, one image at a time (no sharing; %d lamps of the first view) | %.1f |\n"
                  "| speed-up from sharing primary hits | %.2fx |\n",
                  r.unshared_images, unshared_img_s, shared_img_s / unshared_img_s);
    os << buf;
  }
  std::snprintf(buf, sizeof buf,
                "| camera rays saved by sharing (would be re-cast per lamp) | %llu |\n"
                "| whole rig (%d images) at this rate | %.1f s |\n",
                (unsigned long long)r.camera_rays_saved, rig.capture_count(), rig.capture_count() / shared_img_s);
  os << buf;
}

SceneCost scene_cost(const std::string& scene_path, const Rig& rig, const std::vector<int>& views, int repeats) {
  auto scene = Scene::load_gltf(scene_path);
  Integrator integ(*scene, rig.render);
  const int n_cams = int(rig.camera_elevations.size());
  RenderSettings reseeded = rig.render;
  reseeded.seed += 1;
  Integrator again(*scene, reseeded);
  SceneCost c;
  c.scene = scene_path;
  ViewResult out, other;
  double squared_difference = 0, sum = 0;
  size_t values = 0;
  for (int v : views) {
    const PinholeCamera cam = rig.camera(v / n_cams, v % n_cams);
    const std::vector<Lamp> lamps = rig.lamps(v / n_cams);
    c.seconds += best_time(repeats, [&] { integ.render_view(cam, lamps, uint64_t(v), out); });
    c.rays += out.rays.total();
    c.subsurface_rays += out.rays.subsurface;
    c.walks += out.rays.walks;
    c.walks_lost += out.rays.walks_lost;
    c.images += int(lamps.size());
    again.render_view(cam, lamps, uint64_t(v), other);
    for (size_t i = 0; i < out.images.size(); ++i) {
      const std::vector<float>&a = out.images[i].rgb, &b = other.images[i].rgb;
      for (size_t k = 0; k + 2 < a.size(); k += 3) {
        if (a[k] + a[k + 1] + a[k + 2] + b[k] + b[k + 1] + b[k + 2] <= 0) continue;
        for (size_t ch = k; ch < k + 3; ++ch) {
          squared_difference += (double(a[ch]) - b[ch]) * (double(a[ch]) - b[ch]);
          sum += 0.5 * (double(a[ch]) + b[ch]);
          ++values;
        }
      }
    }
  }
  if (values > 0 && sum > 0) c.relative_noise = std::sqrt(squared_difference / 2 / double(values)) / (sum / double(values));
  return c;
}

void print_scene_costs(std::ostream& os, const std::vector<SceneCost>& costs, const Rig& rig, int threads) {
  if (costs.empty()) return;
  char buf[512];
  os << "# capture cost per scene: " << costs[0].images / std::max(1, rig.lamps_per_view()) << " views x "
     << rig.lamps_per_view() << " lamps, " << rig.intrinsics.width << "x" << rig.intrinsics.height << ", spp "
     << rig.render.spp << ", threads " << threads << "\n";
  os << "| scene | rays per image | of which random-walk | walks (lost) | ms per image | time vs first | "
        "relative noise per pixel | time x noise^2 vs first |\n"
        "|---|---|---|---|---|---|---|---|\n";
  const double base = costs[0].seconds / costs[0].images;
  const double base_cost = base * costs[0].relative_noise * costs[0].relative_noise;
  for (const SceneCost& c : costs) {
    const double per = c.seconds / c.images, cost = per * c.relative_noise * c.relative_noise;
    char relative_cost[32] = "–";
    if (base_cost > 0) std::snprintf(relative_cost, sizeof relative_cost, "%.2fx", cost / base_cost);
    std::snprintf(buf, sizeof buf, "| %s | %.0f | %.0f | %llu (%llu) | %.2f | %.2fx | %.3f | %s |\n", c.scene.c_str(),
                  double(c.rays) / c.images, double(c.subsurface_rays) / c.images, (unsigned long long)c.walks,
                  (unsigned long long)c.walks_lost, 1e3 * per, per / base, c.relative_noise, relative_cost);
    os << buf;
  }
}

}  // namespace cider
