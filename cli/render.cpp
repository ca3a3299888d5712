// cider render, cider bench render.
#include <cstdio>
#include <iostream>
#include <memory>
#include <optional>

#include "cider/bench_render.h"
#include "cider/capture.h"
#include "cider/data_files.h"
#include "cider/rig.h"
#include "commands.h"

namespace cider::cli {
namespace {

// Options that override a field of a file: each goes into the file's layout and through the
// file's own checks, so a value the file may not hold is refused with the file's message.
struct Overrides {
  nlohmann::json patch = nlohmann::json::object();
  std::string given;  // "--spp 0 --seed 3", for the message
  template <class T>
  void set(const std::optional<T>& v, const char* option, const char* pointer) {
    if (!v) return;
    patch[nlohmann::json::json_pointer(pointer)] = *v;
    given += std::string(given.empty() ? "" : " ") + option + " " + nlohmann::json(*v).dump();
  }
};

struct RigOverrides {
  std::optional<int> spp, max_depth;
  std::optional<long long> seed;
  std::optional<double> lamp_radius;
  bool noise = false, half = false;

  void add_to(CLI::App* c, bool all) {
    c->add_option("--spp", spp, "override render.spp (camera samples per pixel)");
    c->add_option("--max-depth", max_depth, "override render.max_depth (1 = direct lighting only)");
    if (all) c->add_option("--seed", seed, "override render.seed");
    c->add_option("--lamp-radius", lamp_radius, "override lamps.lamp_radius_m (0 = point lamps)");
    if (all) {
      c->add_flag("--noise", noise, "enable the rig's Poisson-Gaussian sensor noise");
      c->add_flag("--half", half, "store captures as half floats");
    }
  }
  Rig load(const std::string& path) const {
    Rig rig = Rig::load(path);
    Overrides o;
    o.set(spp, "--spp", "/render/spp");
    o.set(max_depth, "--max-depth", "/render/max_depth");
    o.set(seed, "--seed", "/render/seed");
    o.set(lamp_radius, "--lamp-radius", "/lamps/lamp_radius_m");
    if (half) o.set(std::optional<bool>(true), "--half", "/render/half_float");
    if (!o.given.empty()) rig = rig.with(o.patch, o.given);
    if (noise) rig.sensor.enabled = true;
    return rig;
  }
};

}  // namespace

Command add_render(CLI::App& app) {
  struct Args {
    std::string scene, rig;  // rig: empty = the bundled default rig
    RigOverrides overrides;
    CaptureOptions capture;
    std::string shard;
    bool quiet = false;
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = app.add_subcommand("render", "render every capture of a rig into a capture folder");
  c->add_option("scene", a->scene, "object scene (glTF 2.0; materials with CIDER_lafortune, CIDER_microfacet or CIDER_plastic, docs/scene-format.md)")->required()->check(CLI::ExistingFile);
  c->add_option("--rig", a->rig, "rig description (JSON; default: the bundled scenes/rig_default.json)")->check(CLI::ExistingFile);
  c->add_option("--out", a->capture.out_dir, "capture folder to write")->required();
  c->add_flag("--resume", a->capture.resume, "continue an interrupted capture with the same scene and rig");
  c->add_flag("--force", a->capture.force, "replace a capture made with other settings");
  c->add_option("--views", a->capture.only_views, "render only these view indices (turntable * cameras + camera)");
  c->add_option("--shard", a->shard,
                "I/N: render only view v with v mod N = I, beside the other shards' processes; a render with --resume "
                "and no --shard then merges them (docs/pipeline.md)");
  a->overrides.add_to(c, true);
  c->add_flag("--quiet", a->quiet, "no progress line");
  return {c, [a] {
            a->capture.progress = !a->quiet;
            if (!a->shard.empty()) a->capture.shard = Shard::parse(a->shard, "--shard");
            const CaptureSummary s = render_capture(a->scene, a->overrides.load(rig_or_default(a->rig)), a->capture);
            std::printf("render: %d views rendered (%d already done%s), %d images -> %s%s\n", s.views_rendered,
                        s.views_skipped,
                        s.views_from_shards ? (", " + std::to_string(s.views_from_shards) + " by shards").c_str() : "",
                        s.images_written, a->capture.out_dir.c_str(),
                        a->capture.shard.whole() ? "" : (" (shard " + a->capture.shard.to_string() + ", not merged)").c_str());
            std::printf("render: load %.2f s, render %.2f s, write %.2f s, total %.2f s; %.2f Mrays (%.2f Mrays/s)\n",
                        s.seconds_load, s.seconds_render, s.seconds_write, s.seconds_total, s.rays.total() * 1e-6,
                        s.seconds_render > 0 ? s.rays.total() * 1e-6 / s.seconds_render : 0.0);
            return 0;
          }};
}

Command add_bench_render(CLI::App& bench, const Globals& g) {
  struct Args {
    std::string scene, rig;  // empty: the bundled figurine and default rig
    RigOverrides overrides;
    int views = 2, repeats = 3, unshared = 11;
    std::vector<std::string> against;
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = bench.add_subcommand("render", "renderer rays/s against raw Embree casts of the same rays");
  c->add_option("--scene", a->scene, "object scene (default: the bundled scenes/figurine.gltf)")->check(CLI::ExistingFile);
  c->add_option("--rig", a->rig, "rig description (default: the bundled scenes/rig_default.json)")->check(CLI::ExistingFile);
  c->add_option("--views", a->views, "number of views to measure (the first N)")->capture_default_str();
  c->add_option("--repeats", a->repeats, "repetitions per phase (best time kept)")->capture_default_str();
  c->add_option("--unshared-lamps", a->unshared, "lamps rendered one image at a time for the sharing comparison")->capture_default_str();
  a->overrides.add_to(c, false);
  c->add_option("--against", a->against, "also print the capture cost of these scenes next to --scene's (same views and settings)")
      ->check(CLI::ExistingFile);
  return {c, [a, &g] {
            if (a->scene.empty()) a->scene = bundled_file("scenes/figurine.gltf");
            const Rig rig = a->overrides.load(rig_or_default(a->rig));
            std::vector<int> views;
            for (int v = 0; v < std::min(a->views, rig.view_count()); ++v) views.push_back(v);
            const RenderBenchResult r = bench_render(a->scene, rig, views, a->repeats, a->unshared);
            print_render_bench(std::cout, r, rig, g.used_threads());
            if (!a->against.empty()) {
              std::vector<SceneCost> costs{scene_cost(a->scene, rig, views, a->repeats)};
              for (const std::string& s : a->against) costs.push_back(scene_cost(s, rig, views, a->repeats));
              std::cout << "\n";
              print_scene_costs(std::cout, costs, rig, g.used_threads());
            }
            return 0;
          }};
}

}  // namespace cider::cli
