// Resampling: reflectance from noise-free captures equals the true BRDF; texels that face
// away from a camera or lie in a lamp's shadow get no sample; bad captures give clear errors.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <set>
#include <nlohmann/json.hpp>

#include "cider/capture.h"
#include "cider/error.h"
#include "cider/image_io.h"
#include "cider/resample.h"
#include "test_util.h"

using namespace cider;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {

const Vec3 kCentre{0, 0.05, 0};
constexpr double kRadius = 0.03;
// An occluding plate between lamp 1 and the ball (a square at y = 0.11, 2 cm wide).
const Vec3 kPlate{0.012, 0.11, 0.012};
constexpr double kPlateHalf = 0.01;

// Lambert + one broad lobe, varying with latitude only: smooth across a pixel footprint
// everywhere, poles included (a field varying in u would change across the footprint near
// the poles, where all u meet, and the pixel would average different materials).
json smooth_material() {
  double c = std::pow(0.3 * 7 / (2 * test::kPi), 1.0 / 5);
  return {{"rho_d", {0.5, 0.35, 0.2}}, {"lobes", {{{"C", {-c, -c, c}}, {"n", 5.0}}}},
          {"field", {{"type", "uv_waves"}, {"alt", {{"rho_d", {0.2, 0.4, 0.6}}, {"lobes", {{{"C", {-c, -c, c}}, {"n", 5.0}}}}}},
                     {"frequency", {0, 1}}, {"phase", {0.25, 0}}, {"sharpness", 1.0}}}};  // latitude bands
}

Rig test_rig() {
  json j = test::default_rig_json();
  j["turntable"]["angles_deg"] = {0, 180};
  j["cameras"]["elevations_deg"] = {20, 50};
  j["cameras"]["intrinsics"] = {{"width", 400}, {"height", 300}, {"fx", 1400}, {"fy", 1400}, {"cx", 199.5}, {"cy", 149.5}};
  j["lamps"]["arm_angles_deg"] = {45, 225};
  j["lamps"]["elevations_deg"] = {10, 60, 80};
  j["held_out"] = json::array();
  j["render"]["spp"] = 16;
  return Rig::from_json(j, "scenes/rig_default.json");
}

struct Fixture {
  fs::path dir;
  std::string scene, capture;
};

const Fixture& fixture() {
  static Fixture fx = [] {
    Fixture f;
    f.dir = test::temp_dir("resample");
    Mesh ball = test::uv_sphere_mesh(kCentre, kRadius, 96, 192);
    Mesh plate = test::plane_mesh(2 * kPlateHalf, kPlate.y);
    for (auto& p : plate.positions) {
      p.x += float(kPlate.x);
      p.z += float(kPlate.z);
    }
    plate.name = "plate";
    f.scene = (f.dir / "ball.gltf").string();
    test::write_gltf(f.scene, {ball, plate}, {smooth_material(), json{{"rho_d", {0.1, 0.1, 0.1}}}});
    CaptureOptions o;
    o.out_dir = (f.dir / "capture").string();
    o.progress = false;
    render_capture(f.scene, test_rig(), o);
    f.capture = o.out_dir;
    return f;
  }();
  return fx;
}

// Does the segment p -> L cross the plate (analytic, independent of Embree)?
bool plate_blocks(const Vec3& p, const Vec3& L) {
  if ((p.y - kPlate.y) * (L.y - kPlate.y) >= 0) return false;
  double t = (kPlate.y - p.y) / (L.y - p.y);
  Vec3 q = p + t * (L - p);
  return std::abs(q.x - kPlate.x) < kPlateHalf && std::abs(q.z - kPlate.z) < kPlateHalf;
}

}  // namespace

TEST(Resample, ReflectanceEqualsTheTrueBrdf) {
  const Fixture& fx = fixture();
  std::string out = (fx.dir / "samples.bin").string();
  ResampleOptions o;
  o.progress = false;
  o.texels.atlas_resolution = 48;
  o.min_cos = 0.35;  // a stated, stricter grazing threshold than the default 0.1
  ResampleSummary sum = resample_capture(fx.capture, out, o);
  fit::SamplesFile f = fit::read_samples(out);
  auto scene = Scene::load_gltf(fx.scene);
  ASSERT_GT(sum.samples, 2000u);
  double worst = 0;
  size_t n = 0, within = 0;
  std::vector<double> errors;
  for (size_t i = 0; i < f.texels.size(); ++i) {
    const fit::TexelRecord& t = f.texels[i];
    // The ball only, away from its UV poles: there a pixel's footprint spans the whole polar
    // fan of triangles, whose interpolated normals differ, so the pixel averages other normals.
    if (t.surface_id != 0 || t.uv[1] < 0.1 || t.uv[1] > 0.9) continue;
    const MaterialField& m = scene->materials()[scene->meshes()[0].material];
    Lafortune brdf = m.at({t.uv[0], t.uv[1]});
    for (uint64_t k = t.first; k < t.first + t.count; ++k) {
      const fit::SampleRecord& s = f.samples[k];
      Vec3 wi{s.wi[0], s.wi[1], s.wi[2]}, wo{s.wo[0], s.wo[1], s.wo[2]};
      Vec3 truth = brdf.eval(glm::normalize(wi), glm::normalize(wo));
      for (int c = 0; c < 3; ++c) {
        double rel = std::abs(s.rgb[c] - truth[c]) / truth[c];
        worst = std::max(worst, rel);
        within += rel < 0.01;
        errors.push_back(rel);
        if (std::getenv("CIDER_VERBOSE") && rel >= 0.01 && c == 0)
          std::printf("texel %llu uv %.3f %.3f wi.z %.3f wo.z %.3f rel %.4f meas %.5f true %.5f\n", (unsigned long long)t.id,
                      t.uv[0], t.uv[1], wi.z, wo.z, rel, s.rgb[c], truth[c]);
        ++n;
      }
    }
  }
  ASSERT_GT(n, 6000u);
  RecordProperty("worst_relative_error", std::to_string(worst));
  // A pixel is the average over its footprint, the texel one point of it: the two differ
  // where the BRDF or the irradiance is not linear across the footprint (grazing angles,
  // an occluder's corner inside the footprint). With cos >= 0.35 that is rare.
  EXPECT_GE(double(within), 0.995 * n) << "worst " << worst;
  std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
  EXPECT_LT(errors[errors.size() / 2], 1e-3);
}

TEST(Resample, NoSampleFacingAwayOrInShadow) {
  const Fixture& fx = fixture();
  std::string out = (fx.dir / "samples_vis.bin").string();
  ResampleOptions o;
  o.progress = false;
  o.texels.atlas_resolution = 48;
  resample_capture(fx.capture, out, o);
  fit::SamplesFile f = fit::read_samples(out);
  json m = load_manifest(fx.capture);
  // Which (texel, capture) pairs exist.
  std::set<std::pair<uint64_t, uint32_t>> have;
  for (const auto& t : f.texels)
    for (uint64_t k = t.first; k < t.first + t.count; ++k) have.insert({t.id, f.samples[k].capture});
  int facing_away = 0, shadowed = 0, lit_and_seen = 0;
  for (const auto& t : f.texels) {
    if (t.surface_id != 0) continue;
    Vec3 p{t.position[0], t.position[1], t.position[2]}, n{t.normal[0], t.normal[1], t.normal[2]};
    for (const json& c : m["captures"]) {
      const json& v = m["views"][c["view"].get<int>()];
      Vec3 eye{v["camera_center_world_m"][0], v["camera_center_world_m"][1], v["camera_center_world_m"][2]};
      Vec3 L{c["lamp_position_world_m"][0], c["lamp_position_world_m"][1], c["lamp_position_world_m"][2]};
      bool present = have.count({t.id, c["index"].get<uint32_t>()}) > 0;
      if (glm::dot(eye - p, n) <= 0 || glm::dot(L - p, n) <= 0) {
        ++facing_away;
        EXPECT_FALSE(present) << "texel " << t.id << " capture " << c["index"];
      } else if (plate_blocks(p, L)) {
        ++shadowed;
        EXPECT_FALSE(present) << "texel " << t.id << " capture " << c["index"] << " is in the plate's shadow";
      } else {
        lit_and_seen += present;
      }
    }
  }
  EXPECT_GT(facing_away, 1000);
  EXPECT_GT(shadowed, 20);  // the plate does shadow part of the ball
  EXPECT_GT(lit_and_seen, 1000);
}

TEST(Resample, BadCapturesGiveClearErrors) {
  const Fixture& fx = fixture();
  // A copy of the capture to break in different ways.
  auto broken = [&](const std::string& name) {
    fs::path d = fx.dir / name;
    fs::remove_all(d);
    fs::copy(fx.capture, d, fs::copy_options::recursive);
    return d;
  };
  ResampleOptions o;
  o.progress = false;
  o.texels.atlas_resolution = 16;
  auto expect_error = [&](const fs::path& cap, const std::string& part) {
    try {
      resample_capture(cap.string(), (cap / "s.bin").string(), o);
      ADD_FAILURE() << "expected an error mentioning " << part;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
    }
  };
  fs::path missing = broken("missing");
  fs::remove(missing / capture_image_name({1, 0, 0, 1}));
  expect_error(missing, "t01_c00_a00_l01.exr");
  fs::path nan = broken("nan");
  {
    std::string p = (nan / capture_image_name({0, 1, 1, 2})).string();
    ExrImage img = read_exr(p);
    for (float& v : img.pixels) v = std::nanf("");
    write_exr(p, img.width, img.height, img.channels, img.pixels);
    expect_error(nan, "NaN");
  }
  fs::path size = broken("size");
  {
    std::string p = (size / capture_image_name({0, 0, 0, 0})).string();
    write_exr(p, 10, 10, {"R", "G", "B"}, std::vector<float>(300, 0.f));
    expect_error(size, "manifest's camera");
  }
  fs::path incomplete = broken("incomplete");
  {
    json m = load_manifest(incomplete.string());
    m["status"] = "incomplete";
    std::ofstream(incomplete / "manifest.json") << m.dump();
    expect_error(incomplete, "incomplete");
  }
  EXPECT_THROW(resample_capture((fx.dir / "nothing").string(), (fx.dir / "s.bin").string(), o), Error);
}

// The normal-error study axis: the resampler's normals are tilted by |N(0, sigma)| in a
// random direction, the true ones are kept in the header for scoring.
TEST(Resample, NormalNoisePerturbsTheUsedNormalsAndKeepsTheTruth) {
  const Fixture& fx = fixture();
  std::string out = (fx.dir / "samples_noisy_normals.bin").string();
  ResampleOptions o;
  o.progress = false;
  o.texels.atlas_resolution = 24;
  o.normal_noise_deg = 5.0;
  resample_capture(fx.capture, out, o);
  fit::SamplesFile f = fit::read_samples(out);
  ASSERT_TRUE(f.header.contains("true_normals"));
  ASSERT_EQ(f.header["true_normals"].size(), f.texels.size());
  double sum = 0;
  for (size_t i = 0; i < f.texels.size(); ++i) {
    const auto& t = f.texels[i];
    Vec3 used{t.normal[0], t.normal[1], t.normal[2]};
    Vec3 truth{f.header["true_normals"][i][0], f.header["true_normals"][i][1], f.header["true_normals"][i][2]};
    sum += std::acos(std::clamp(glm::dot(glm::normalize(used), glm::normalize(truth)), -1.0, 1.0)) * 180 / test::kPi;
  }
  // E|N(0, sigma)| = sigma sqrt(2/pi) = 3.99 deg for sigma = 5.
  EXPECT_NEAR(sum / f.texels.size(), 5.0 * std::sqrt(2 / test::kPi), 0.4);
}
