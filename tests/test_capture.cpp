// The capture folder: manifest contents and conventions, images that read back to the
// rendered radiance, resuming after an interruption, refusing to mix settings, noise.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "cider/capture.h"
#include "cider/preflight.h"
#include "cider/error.h"
#include "cider/image_io.h"
#include "cider/isa.h"
#include "test_util.h"

using namespace cider;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {

Rig tiny_rig() {
  // The calibration cube resolves next to the default rig.
  return Rig::from_json(test::tiny_rig_json(40, 30), "scenes/rig_default.json");
}

CaptureOptions options(const fs::path& dir) {
  CaptureOptions o;
  o.out_dir = dir.string();
  o.progress = false;
  return o;
}

}  // namespace

TEST(Capture, ManifestDescribesEveryCaptureAndConvention) {
  fs::path dir = test::temp_dir("capture");
  Rig rig = tiny_rig();
  CaptureSummary s = render_capture("scenes/figurine.gltf", rig, options(dir));
  EXPECT_EQ(s.views_rendered, 4);
  EXPECT_EQ(s.images_written, 12);
  json m = load_manifest(dir.string());
  EXPECT_EQ(m["status"], "complete");
  ASSERT_EQ(m["captures"].size(), 12u);
  ASSERT_EQ(m["views"].size(), 4u);
  int held = 0;
  for (const json& c : m["captures"]) {
    EXPECT_TRUE(fs::exists(dir / c["image"].get<std::string>()));
    held += c["held_out"].get<bool>();
    for (const char* k : {"turntable", "camera", "arm", "lamp", "lamp_position_world_m", "lamp_intensity_W_per_sr"})
      EXPECT_TRUE(c.contains(k)) << k;
  }
  EXPECT_EQ(held, 3);  // view (turntable 1, camera 1) under its 3 lamps
  for (const char* k : {"pixel_center", "depth", "normals", "camera_pose", "units", "world_frame"})
    EXPECT_TRUE(m["conventions"].contains(k)) << k;
  for (const char* k : {"load", "render", "write", "total"}) EXPECT_TRUE(m["timings_s"].contains(k)) << k;
  EXPECT_TRUE(fs::exists(dir / m["scene"]["file"].get<std::string>()));
  // The calibration session: the cube at each calibration angle seen by every camera.
  ASSERT_TRUE(m.contains("calibration"));
  EXPECT_EQ(m["calibration"]["images"].size(), 4u * 2u);
  for (const json& c : m["calibration"]["images"]) EXPECT_TRUE(fs::exists(dir / c["image"].get<std::string>()));
  EXPECT_TRUE(fs::exists(dir / m["calibration"]["scene"].get<std::string>()));
  EXPECT_TRUE(fs::exists(dir / "scene" / "figurine.bin"));
  // The pose in the manifest is the rig's camera, and lamps are where the rig puts them.
  const json& v3 = m["views"][3];
  PinholeCamera cam = rig.camera(1, 1);
  for (int r = 0; r < 3; ++r) {
    EXPECT_NEAR(v3["t_world_to_camera"][r].get<double>(), cam.t[r], 1e-12);
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(v3["R_world_to_camera"][r][c].get<double>(), cam.R[c][r], 1e-12);
  }
  // The images hold exactly what the integrator renders.
  auto scene = Scene::load_gltf("scenes/figurine.gltf");
  std::vector<Lamp> lamps = rig.lamps(1);
  ViewResult ref = Integrator(*scene, rig.render).render_view(cam, lamps, 3);
  for (int l = 0; l < 3; ++l) {
    ExrImage img = read_exr((dir / capture_image_name({1, 1, 0, l})).string());
    ASSERT_EQ(img.channels, (std::vector<std::string>{"R", "G", "B"}));
    EXPECT_EQ(img.pixels, ref.images[l].rgb);
  }
  ExrImage truth = read_exr((dir / view_truth_name(3)).string());
  int mask = truth.channel("mask"), z = truth.channel("Z"), px = truth.channel("P.X");
  ASSERT_GE(mask, 0);
  ASSERT_GE(z, 0);
  int object_pixels = 0;
  for (int p = 0; p < truth.width * truth.height; ++p) {
    const float* q = &truth.pixels[p * truth.channels.size()];
    if (q[mask] == 0) continue;
    ++object_pixels;
    // Depth z is the camera-space z of the position layer.
    EXPECT_NEAR(q[z], cam.depth_z({q[px], q[px + 1], q[px + 2]}), 1e-5);
  }
  EXPECT_GT(object_pixels, 100);
}

TEST(Capture, ResumesAfterInterruptionAndRefusesOtherSettings) {
  fs::path dir = test::temp_dir("resume");
  Rig rig = tiny_rig();
  render_capture("scenes/figurine.gltf", rig, options(dir));
  auto when = fs::last_write_time(dir / capture_image_name({0, 0, 0, 0}));
  // Simulate an interruption: the last image of view 2 never got written.
  fs::remove(dir / capture_image_name({1, 0, 0, 2}));
  CaptureOptions o = options(dir);
  EXPECT_THROW(render_capture("scenes/figurine.gltf", rig, o), Error);  // neither --resume nor --force
  o.resume = true;
  CaptureSummary s = render_capture("scenes/figurine.gltf", rig, o);
  EXPECT_EQ(s.views_rendered, 1);
  EXPECT_EQ(s.views_skipped, 3);
  EXPECT_TRUE(fs::exists(dir / capture_image_name({1, 0, 0, 2})));
  EXPECT_EQ(fs::last_write_time(dir / capture_image_name({0, 0, 0, 0})), when);  // finished work kept
  EXPECT_EQ(load_manifest(dir.string())["status"], "complete");
  // A different rig cannot be mixed into this capture.
  Rig other = rig;
  other.render.seed = 99;
  try {
    render_capture("scenes/figurine.gltf", other, o);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("different scene, rig or renderer model"), std::string::npos) << e.what();
  }
}

TEST(Capture, ShardedRenderMergedEqualsTheRenderInOneProcess) {
  const Rig rig = tiny_rig();
  const fs::path whole = test::temp_dir("render_whole"), sharded = test::temp_dir("render_sharded");
  render_capture("scenes/figurine.gltf", rig, options(whole));
  // Three shards finishing in the order 2, 0, 1; shard 0 is "killed" (an image lost) and resumes.
  for (size_t i : {2, 0, 1}) {
    CaptureOptions o = options(sharded);
    o.shard = {i, 3};
    const CaptureSummary s = render_capture("scenes/figurine.gltf", rig, o);
    EXPECT_EQ(s.views_rendered, i == 0 ? 2 : 1);  // views 0, 3 | 1 | 2 of 4
    EXPECT_FALSE(fs::exists(sharded / "manifest.json")) << "a shard must not write the manifest";
  }
  EXPECT_FALSE(fs::exists(sharded / "scene"));
  fs::remove(sharded / capture_image_name({1, 1, 0, 2}));  // view 3, shard 0's
  CaptureOptions again = options(sharded);
  again.shard = {0, 3};
  CaptureSummary s0 = render_capture("scenes/figurine.gltf", rig, again);
  EXPECT_EQ(s0.views_rendered, 1);
  EXPECT_EQ(s0.views_skipped, 1);
  // Without --resume the shards are not merged silently; with it they are.
  EXPECT_THROW(render_capture("scenes/figurine.gltf", rig, options(sharded)), Error);
  CaptureOptions merge = options(sharded);
  merge.resume = true;
  const CaptureSummary m = render_capture("scenes/figurine.gltf", rig, merge);
  EXPECT_EQ(m.views_rendered, 0);
  EXPECT_EQ(m.views_from_shards, 4);

  auto a = test::folder_contents(whole), b = test::folder_contents(sharded, {"shards"});
  ASSERT_EQ(a.size(), b.size());
  for (const auto& [name, bytes] : a) {
    ASSERT_TRUE(b.count(name)) << name;
    if (name == "manifest.json") {
      json ma = json::parse(bytes), mb = json::parse(b[name]);
      EXPECT_EQ(mb["timings_s"]["shards"].size(), 3u);
      for (json* m : {&ma, &mb}) {  // the times
        m->erase("timings_s");
        (*m)["calibration"].erase("render_s");
      }
      EXPECT_TRUE(ma == mb) << json::diff(ma, mb).dump();  // files, rays, status: everything else
    } else {
      EXPECT_TRUE(bytes == b[name]) << name << " differs";
    }
  }
  // A shard of another rig is refused; so is --force with a shard.
  Rig other = rig;
  other.render.seed = 99;
  CaptureOptions o = options(sharded);
  o.shard = {1, 3};
  EXPECT_THROW(render_capture("scenes/figurine.gltf", other, o), Error);
  o.force = true;
  EXPECT_THROW(render_capture("scenes/figurine.gltf", rig, o), Error);
}

TEST(Capture, SensorNoiseIsPoissonGaussianAroundTheCleanImage) {
  fs::path clean = test::temp_dir("clean"), noisy = test::temp_dir("noisy");
  Rig rig = tiny_rig();
  rig.render.spp = 4;
  render_capture("scenes/figurine.gltf", rig, options(clean));
  rig.sensor.enabled = true;
  rig.sensor.gain_e_per_unit = 2000;
  rig.sensor.read_noise_e = 3;
  render_capture("scenes/figurine.gltf", rig, options(noisy));
  double sum_d = 0, sum_var_pred = 0, sum_sq = 0;
  int n = 0;
  for (int l = 0; l < 3; ++l) {
    ExrImage a = read_exr((clean / capture_image_name({0, 0, 0, l})).string());
    ExrImage b = read_exr((noisy / capture_image_name({0, 0, 0, l})).string());
    for (size_t i = 0; i < a.pixels.size(); ++i) {
      if (a.pixels[i] < 0.02) continue;  // well above the read noise (and the clip at 0)
      double d = b.pixels[i] - a.pixels[i];
      sum_d += d;
      sum_sq += d * d;
      sum_var_pred += (a.pixels[i] * 2000 + 9) / (2000.0 * 2000.0);
      ++n;
    }
  }
  ASSERT_GT(n, 200);
  EXPECT_NEAR(sum_d / n, 0.0, 4 * std::sqrt(sum_var_pred) / n);  // unbiased
  EXPECT_NEAR(sum_sq / sum_var_pred, 1.0, 0.15);                  // variance g L + sigma^2 (in electrons)
}

TEST(Capture, TruncatedImageGivesAClearError) {
  fs::path dir = test::temp_dir("trunc");
  write_exr((dir / "a.exr").string(), 8, 8, {"R", "G", "B"}, std::vector<float>(192, 0.5f));
  EXPECT_EQ(read_exr((dir / "a.exr").string()).pixels[5], 0.5f);
  fs::resize_file(dir / "a.exr", fs::file_size(dir / "a.exr") / 2);
  try {
    read_exr((dir / "a.exr").string());
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("a.exr"), std::string::npos);
  }
  EXPECT_THROW(read_exr((dir / "missing.exr").string()), Error);
  EXPECT_THROW(load_manifest(dir.string()), Error);  // no manifest: not a capture
}

// The capture's identity covers the calibration cube by content, not only by the name the rig
// gives it: before session 5 a changed cube kept the old calibration images on resume.
TEST(Capture, IdentityCoversTheCalibrationCubesContent) {
  fs::path dir = test::temp_dir("identity");
  for (const char* f : {"rig_default.json", "calibration_cube.gltf", "calibration_cube.bin"})
    fs::copy_file(fs::path("scenes") / f, dir / f, fs::copy_options::overwrite_existing);
  const std::string before = capture_config_hash("scenes/figurine.gltf", Rig::load((dir / "rig_default.json").string()));
  EXPECT_EQ(before, capture_config_hash("scenes/figurine.gltf", Rig::load((dir / "rig_default.json").string())));
  {
    std::fstream bin(dir / "calibration_cube.bin", std::ios::in | std::ios::out | std::ios::binary);
    const char first = char(bin.get());
    bin.seekp(0);
    bin.put(char(first ^ 1));  // the first vertex moves
  }
  EXPECT_NE(before, capture_config_hash("scenes/figurine.gltf", Rig::load((dir / "rig_default.json").string())));
  fs::remove(dir / "calibration_cube.bin");
  try {
    capture_config_hash("scenes/figurine.gltf", Rig::load((dir / "rig_default.json").string()));
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("calibration_cube.bin"), std::string::npos) << e.what();
  }
}

// A rig changed in code is checked before anything is written: the manifest must read back.
TEST(Capture, AnInconsistentRigIsRefusedBeforeRendering) {
  fs::path dir = test::temp_dir("bad_rig");
  Rig rig = tiny_rig();
  rig.camera_elevations.pop_back();  // the held-out rule names camera 1, which is gone
  try {
    render_capture("scenes/figurine.gltf", rig, options(dir));
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("held_out[0].camera"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(dir / "manifest.json"));
}

// The directional albedo estimate against closed forms: a Lambertian reflects rho_d from
// every direction; a lobe Cz^n (wi.z wo.z)^n reflects Cz^n 2 pi / (n + 2) at normal
// incidence, its largest value.
TEST(Preflight, DirectionalAlbedoMatchesClosedForms) {
  Lafortune lambert;
  lambert.rho_d = {0.3, 0.8, 0.5};
  AlbedoPeak a = max_directional_albedo(lambert);
  EXPECT_NEAR(a.albedo, 0.8, 1e-12);
  Lafortune lobe;
  lobe.lobe_count = 1;
  const double n = 20, cz = std::pow(0.8 * (n + 2) / (2 * std::numbers::pi), 1 / n);
  lobe.lobes[0] = {0, 0, cz, n};
  a = max_directional_albedo(lobe);
  EXPECT_NEAR(a.albedo, 0.8, 0.008) << "1% of the closed form";
  EXPECT_EQ(a.theta_deg, 0);
}

// Lamps or cameras inside the object, and a rig with no training capture, are named.
TEST(Preflight, NamesLampsAndCamerasInsideTheObjectAndNoTrainingView) {
  const MaterialField grey = MaterialField::lambert({0.5, 0.5, 0.5}, "grey");
  bool outward = true;  // the ball's triangles wound outward (glTF's rule) or inward: both work
  auto check = [&](const Rig& rig, double radius) {
    const Vec3 c(0, rig.center_height, 0);
    const Mesh ball = outward ? test::uv_sphere_mesh(c, radius, 24, 48) : test::sphere_mesh(c, radius, 24, 48);
    return preflight(*Scene::from_meshes({ball}, {grey}, "test"), rig, "test.gltf");
  };
  auto has = [](const std::vector<std::string>& w, const std::string& what) {
    for (const std::string& s : w)
      if (s.find(what) != std::string::npos) return true;
    return false;
  };
  Rig rig = tiny_rig();
  for (bool out : {true, false}) {
    outward = out;
    auto w = check(rig, 0.02);
    EXPECT_FALSE(has(w, "inside the object")) << (w.empty() ? "" : w[0]);
    EXPECT_FALSE(has(w, "held out"));
    // A ball larger than the lamp arc (its lamps inside, the cameras outside).
    Rig lamps_in = rig;
    lamps_in.lamp_arc_radius = 0.5 * rig.camera_radius;
    w = check(lamps_in, 0.75 * rig.camera_radius);
    EXPECT_TRUE(has(w, "lamp position(s) are inside the object (turntable 0 lamp 0")) << ::testing::PrintToString(w);
    EXPECT_FALSE(has(w, "camera(s) are inside"));
    // The cameras inside too.
    w = check(lamps_in, 1.5 * rig.camera_radius);
    EXPECT_TRUE(has(w, "camera(s) are inside the object (view 0")) << ::testing::PrintToString(w);
  }
  // Every capture held out: a rule with no key matches them all.
  Rig all_held = rig;
  all_held.held_out = {HeldOutRule{}};
  EXPECT_TRUE(has(check(all_held, 0.02), "every capture is held out"));
}

// Setups that cannot give a result are refused before anything is written; ones that give a
// poor result are named (and recorded in the manifest).
TEST(Preflight, RefusesWhatCannotWorkAndNamesWhatWorksPoorly) {
  const Rig rig = tiny_rig();
  auto check = [&](std::vector<Mesh> meshes, MaterialField mat) {
    return preflight(*Scene::from_meshes(std::move(meshes), {std::move(mat)}, "test"), rig, "test.gltf");
  };
  const MaterialField grey = MaterialField::lambert({0.5, 0.5, 0.5}, "grey");
  EXPECT_TRUE(check({test::plane_mesh(0.04, rig.center_height)}, grey).empty());
  // Every triangle degenerate; one of three.
  Mesh flat = test::plane_mesh(0.04, rig.center_height);
  for (auto& p : flat.positions) p.x = 0;
  try {
    check({flat}, grey);
    ADD_FAILURE() << "all-degenerate mesh accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("test.gltf: every one of its 2 triangles is degenerate"), std::string::npos) << e.what();
  }
  Mesh some = test::plane_mesh(0.04, rig.center_height);
  some.indices.insert(some.indices.end(), {0, 0, 1});
  auto w = check({some}, grey);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_EQ(w[0], "1 of 3 triangles are degenerate (zero area) and are never hit");
  // Out of every camera's sight: refused.
  try {
    check({test::plane_mesh(0.04, 50.0)}, grey);
    ADD_FAILURE() << "an object no camera sees was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("no camera of the rig sees any part of the object"), std::string::npos) << e.what();
  }
  // A 4 mm plate 10 cm off the axis: the views at turntable 90 deg see it, those at 0 do not.
  Mesh aside = test::plane_mesh(0.004, rig.center_height);
  for (auto& p : aside.positions) p.x += 0.1f;
  w = check({aside}, grey);
  ASSERT_FALSE(w.empty());
  EXPECT_EQ(w[0], "2 of 4 views see nothing of the object (views 0, 1)");
  // A 30 cm object overfills every view.
  w = check({test::plane_mesh(0.30, rig.center_height)}, grey);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_NE(w[0].find("in 4 of 4 views the object runs past the frame"), std::string::npos) << w[0];
  // A focal length near 0 (a field of view near 180 deg): the object is a point in every view,
  // at the image centre, a corner of 4 pixels.
  Rig wide = rig;
  wide.intrinsics.fx = wide.intrinsics.fy = 0.01;
  w = preflight(*Scene::from_meshes({test::plane_mesh(0.04, rig.center_height)}, {grey}, "test"), wide, "test.gltf");
  ASSERT_EQ(w.size(), 1u);
  EXPECT_NE(w[0].find("in 4 of 4 views the object covers fewer than 25 pixels (worst: view 0, 4 pixels; fx 0.01"),
            std::string::npos)
      << w[0];
  // A lobe reflecting 1.5 of what it receives at normal incidence.
  MaterialField bright = grey;
  bright.name = "bright";
  bright.base.rho_d = Vec3(0.0);
  bright.base.lobe_count = 1;
  bright.base.lobes[0] = {0, 0, std::pow(1.5 * 22 / (2 * std::numbers::pi), 1 / 20.0), 20};
  w = check({test::plane_mesh(0.04, rig.center_height)}, bright);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_NE(w[0].find("material \"bright\" (base) reflects more energy than it receives: directional albedo 1.5"),
            std::string::npos)
      << w[0];
}

namespace {
// How two captures' images differ: channels that differ, of how many, and the worst relative difference.
struct Spread {
  size_t differing = 0, channels = 0;
  double worst = 0;
};
Spread image_spread(const fs::path& a_dir, const fs::path& b_dir) {
  Spread s;
  for (const auto& [file, bytes] : test::folder_contents(a_dir)) {
    if (!file.starts_with("images/")) continue;
    const ExrImage a = read_exr((a_dir / file).string()), b = read_exr((b_dir / file).string());
    if (a.pixels.size() != b.pixels.size()) return {1, 1, INFINITY};
    for (size_t i = 0; i < a.pixels.size(); ++i) {
      const double d = std::abs(double(a.pixels[i]) - b.pixels[i]), m = std::max(std::abs(a.pixels[i]), std::abs(b.pixels[i]));
      s.differing += d > 0;
      ++s.channels;
      if (m > 0) s.worst = std::max(s.worst, d / m);
    }
  }
  return s;
}
}  // namespace

// Images on every kernel level the CPU runs ($CIDER_ISA) and on Embree's lowest and default
// paths ($CIDER_EMBREE_CONFIG, passed to its device). The direct path (point lamps) is
// bit-identical across cider's levels with Embree pinned; Embree's SSE4.2 path against its
// default (AVX-512 here) moves 14 % of the channels by at most 7.5e-4 relative (its hits
// differ in their last bits; bound 1e-3). The general path (area lamps, a bounce) differs
// across cider's levels in 0.2-0.3 % of the channels by at most 1.2e-7 relative, one float
// ulp (its shading kernels use libmvec, whose SSE and AVX variants differ by ulps; bound
// 1e-6). Measured spreads are printed.
TEST(Capture, ImagesOnEveryKernelLevelAndEmbreePath) {
  const Isa chosen = kernel_isa();
  for (bool general : {false, true}) {
    Rig rig = tiny_rig();
    if (general) rig = rig.with({{"lamps", {{"lamp_radius_m", 0.005}}}, {"render", {{"max_depth", 2}}}}, "test");
    const char* path = general ? "general" : "direct";
    std::map<std::string, fs::path> first;  // by Embree configuration
    for (const char* embree : {"isa=sse4.2", ""})
      for (Isa level : runnable_isas()) {
        set_kernel_isa(level);
        ::setenv("CIDER_EMBREE_CONFIG", embree, 1);
        const fs::path dir = test::temp_dir(std::string("paths_") + path + "_" + to_string(level) + (*embree ? "_sse" : ""));
        render_capture("scenes/figurine.gltf", rig, options(dir));
        if (!first.count(embree)) {
          first[embree] = dir;
          continue;
        }
        const Spread s = image_spread(first[embree], dir);
        std::printf("%s path, Embree \"%s\": %s against %s: %zu of %zu channels differ, worst relative %.3g\n", path, embree,
                    to_string(level), to_string(runnable_isas()[0]), s.differing, s.channels, s.worst);
        if (!general) {
          EXPECT_EQ(s.differing, 0u) << path << " path at " << to_string(level);
        }
        EXPECT_LT(s.worst, 1e-6) << path << " path at " << to_string(level);
      }
    const Spread e = image_spread(first[""], first["isa=sse4.2"]);
    std::printf("%s path: Embree SSE4.2 against its default: %zu of %zu channels differ, worst relative %.3g\n", path,
                e.differing, e.channels, e.worst);
    EXPECT_LT(e.worst, 1e-3) << path;
  }
  ::unsetenv("CIDER_EMBREE_CONFIG");
  set_kernel_isa(chosen);
}
