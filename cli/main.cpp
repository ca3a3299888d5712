// cider: the command-line front end. Each subcommand parses options and calls one stage's
// library; all the work lives in the libraries.
#include <tbb/global_control.h>
#include <tbb/info.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <iostream>
#include <memory>

#include "cider/bench_render.h"
#include "cider/capture.h"
#include "cider/error.h"
#include "cider/rig.h"

namespace {

struct RenderArgs {
  std::string scene, rig = "scenes/rig_default.json", out;
  bool resume = false, force = false, quiet = false, noise = false, half = false;
  std::vector<int> views;
  int spp = 0, max_depth = 0;
  long long seed = -1;
  double lamp_radius = -1;
};

void apply_overrides(cider::Rig& rig, const RenderArgs& a) {
  if (a.spp > 0) rig.render.spp = a.spp;
  if (a.max_depth > 0) rig.render.max_depth = a.max_depth;
  if (a.seed >= 0) rig.render.seed = uint64_t(a.seed);
  if (a.lamp_radius >= 0) rig.lamp_radius = a.lamp_radius;
  if (a.noise) rig.sensor.enabled = true;
  if (a.half) rig.half_float = true;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"cider: synthetic reflectance-measurement rig, recovery and scoring"};
  app.require_subcommand(1);
  int threads = 0;
  app.add_option("--threads", threads, "worker threads (default: all cores); results do not depend on it");

  RenderArgs ra;
  CLI::App* render = app.add_subcommand("render", "render every capture of a rig into a capture folder");
  render->add_option("scene", ra.scene, "object scene (glTF 2.0 with the CIDER_lafortune extension)")->required()->check(CLI::ExistingFile);
  render->add_option("--rig", ra.rig, "rig description (JSON)")->capture_default_str()->check(CLI::ExistingFile);
  render->add_option("--out", ra.out, "capture folder to write")->required();
  render->add_flag("--resume", ra.resume, "continue an interrupted capture with the same scene and rig");
  render->add_flag("--force", ra.force, "replace a capture made with other settings");
  render->add_option("--views", ra.views, "render only these view indices (turntable * cameras + camera)");
  render->add_option("--spp", ra.spp, "override render.spp (camera samples per pixel)");
  render->add_option("--max-depth", ra.max_depth, "override render.max_depth (1 = direct lighting only)");
  render->add_option("--seed", ra.seed, "override render.seed");
  render->add_option("--lamp-radius", ra.lamp_radius, "override lamps.lamp_radius_m (0 = point lamps)");
  render->add_flag("--noise", ra.noise, "enable the rig's Poisson-Gaussian sensor noise");
  render->add_flag("--half", ra.half, "store captures as half floats");
  render->add_flag("--quiet", ra.quiet, "no progress line");

  CLI::App* bench = app.add_subcommand("bench", "benchmarks (print a table)");
  bench->require_subcommand(1);
  RenderArgs ba;
  ba.scene = "scenes/figurine.gltf";
  int bench_views = 2, repeats = 3, unshared = 11;
  CLI::App* bench_render = bench->add_subcommand("render", "renderer rays/s against raw Embree casts of the same rays");
  bench_render->add_option("--scene", ba.scene, "object scene")->default_val("scenes/figurine.gltf")->check(CLI::ExistingFile);
  bench_render->add_option("--rig", ba.rig, "rig description")->capture_default_str()->check(CLI::ExistingFile);
  bench_render->add_option("--views", bench_views, "number of views to measure (the first N)")->capture_default_str();
  bench_render->add_option("--repeats", repeats, "repetitions per phase (best time kept)")->capture_default_str();
  bench_render->add_option("--unshared-lamps", unshared, "lamps rendered one image at a time for the sharing comparison")->capture_default_str();
  bench_render->add_option("--spp", ba.spp, "override render.spp");
  bench_render->add_option("--max-depth", ba.max_depth, "override render.max_depth");
  bench_render->add_option("--lamp-radius", ba.lamp_radius, "override lamps.lamp_radius_m");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0) limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, threads);
  int used_threads = threads > 0 ? threads : tbb::info::default_concurrency();

  try {
    if (render->parsed()) {
      cider::Rig rig = cider::Rig::load(ra.rig);
      apply_overrides(rig, ra);
      cider::CaptureOptions opt;
      opt.out_dir = ra.out;
      opt.resume = ra.resume;
      opt.force = ra.force;
      opt.progress = !ra.quiet;
      opt.only_views = ra.views;
      cider::CaptureSummary s = cider::render_capture(ra.scene, rig, opt);
      std::printf("render: %d views rendered (%d already done), %d images -> %s\n", s.views_rendered, s.views_skipped,
                  s.images_written, ra.out.c_str());
      std::printf("render: load %.2f s, render %.2f s, write %.2f s, total %.2f s; %.2f Mrays (%.2f Mrays/s)\n",
                  s.seconds_load, s.seconds_render, s.seconds_write, s.seconds_total, s.rays.total() * 1e-6,
                  s.seconds_render > 0 ? s.rays.total() * 1e-6 / s.seconds_render : 0.0);
    } else if (bench_render->parsed()) {
      cider::Rig rig = cider::Rig::load(ba.rig);
      apply_overrides(rig, ba);
      std::vector<int> views;
      for (int v = 0; v < std::min(bench_views, rig.view_count()); ++v) views.push_back(v);
      cider::RenderBenchResult r = cider::bench_render(ba.scene, rig, views, repeats, unshared);
      cider::print_render_bench(std::cout, r, rig, used_threads);
    }
  } catch (const cider::Error& e) {
    std::fprintf(stderr, "cider: error: %s\n", e.what());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cider: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
