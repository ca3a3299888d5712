// Resampling: reflectance from noise-free captures equals the true BRDF; texels that face
// away from a camera or lie in a lamp's shadow get no sample; bad captures give clear errors.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <set>
#include <nlohmann/json.hpp>

#include "cider/capture.h"
#include "cider/creases.h"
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

// Relative errors of every sample's reflectance against the true BRDF at its directions, on
// the ball away from its UV poles (there a pixel's footprint spans the whole polar fan of
// triangles, whose interpolated normals differ, so the pixel averages other normals).
std::vector<double> reflectance_errors(const std::string& samples_path, double* worst_out = nullptr) {
  fit::SamplesFile f = fit::read_samples(samples_path);
  auto scene = Scene::load_gltf(fixture().scene);
  double worst = 0;
  std::vector<double> errors;
  for (size_t i = 0; i < f.texels.size(); ++i) {
    const fit::TexelRecord& t = f.texels[i];
    if (t.surface_id != 0 || t.uv[1] < 0.1 || t.uv[1] > 0.9) continue;
    const MaterialField& m = scene->materials()[scene->meshes()[0].material];
    Lafortune brdf = m.at({t.uv[0], t.uv[1]}).lafortune;
    for (uint64_t k = t.first; k < t.first + t.count; ++k) {
      const fit::SampleRecord& s = f.samples[k];
      Vec3 wi{s.wi[0], s.wi[1], s.wi[2]}, wo{s.wo[0], s.wo[1], s.wo[2]};
      Vec3 truth = brdf.eval(glm::normalize(wi), glm::normalize(wo));
      for (int c = 0; c < 3; ++c) {
        double rel = std::abs(s.rgb[c] - truth[c]) / truth[c];
        worst = std::max(worst, rel);
        errors.push_back(rel);
        if (std::getenv("CIDER_VERBOSE") && rel >= 0.01 && c == 0)
          std::printf("texel %llu uv %.3f %.3f wi.z %.3f wo.z %.3f rel %.4f meas %.5f true %.5f\n", (unsigned long long)t.id,
                      t.uv[0], t.uv[1], wi.z, wo.z, rel, s.rgb[c], truth[c]);
      }
    }
  }
  if (worst_out) *worst_out = worst;
  return errors;
}

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

TEST(Resample, ReflectanceEqualsTheTrueBrdf) {
  const Fixture& fx = fixture();
  std::string out = (fx.dir / "samples.bin").string();
  ResampleOptions o;
  o.progress = false;
  o.texels.atlas_resolution = 48;
  o.min_cos = 0.35;  // a stated, stricter grazing threshold than the default 0.1
  ResampleSummary sum = resample_capture(fx.capture, out, o);
  ASSERT_GT(sum.samples, 2000u);
  double worst = 0;
  const std::vector<double> errors = reflectance_errors(out, &worst);
  const size_t n = errors.size();
  const size_t within = size_t(std::count_if(errors.begin(), errors.end(), [](double e) { return e < 0.01; }));
  ASSERT_GT(n, 6000u);
  RecordProperty("worst_relative_error", std::to_string(worst));
  // A pixel is the average over its footprint, the texel one point of it: the two differ
  // where the BRDF or the irradiance is not linear across the footprint (grazing angles,
  // an occluder's corner inside the footprint). With cos >= 0.35 that is rare.
  EXPECT_GE(double(within), 0.995 * n) << "worst " << worst;
  EXPECT_LT(median(errors), 1e-3);
}

// The calibration-error axis: every view of one rig camera gets the same pose error, of
// exactly the stated size, in the lab frame (a miscalibrated camera on the arc), drawn from
// the seed.
TEST(Resample, PerturbedCamerasHaveExactlyTheStatedError) {
  const Rig rig = test_rig();
  const double deg = 0.05, mm = 0.3;
  for (int c = 0; c < 2; ++c) {
    std::vector<PinholeCamera> lab_poses;
    for (double a : rig.turntable_angles) {
      const PinholeCamera truth = rig.camera_at(a, c);
      const PinholeCamera p = perturb_camera(truth, c, deg, mm, 11);
      const glm::dmat3 dR = p.R * glm::transpose(truth.R);
      const double angle = std::acos(std::clamp((dR[0][0] + dR[1][1] + dR[2][2] - 1) / 2, -1.0, 1.0)) * 180 / test::kPi;
      EXPECT_NEAR(angle, deg, 1e-6) << "camera " << c;
      EXPECT_NEAR(glm::length(p.center() - truth.center()) * 1e3, mm, 1e-9) << "camera " << c;
      // Back to the lab frame (x_world = R_y(a)^T x_lab): the same pose for every view.
      PinholeCamera lab = p;
      lab.R = p.R * glm::transpose(turntable_rotation(a));
      lab_poses.push_back(lab);
      const PinholeCamera again = perturb_camera(truth, c, deg, mm, 11);
      EXPECT_EQ(again.R, p.R);
      EXPECT_EQ(again.t, p.t);
    }
    for (size_t k = 1; k < lab_poses.size(); ++k) {
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) EXPECT_NEAR(lab_poses[k].R[i][j], lab_poses[0].R[i][j], 1e-12);
      for (int i = 0; i < 3; ++i) EXPECT_NEAR(lab_poses[k].t[i], lab_poses[0].t[i], 1e-12);
    }
  }
  // Other cameras and other seeds: other directions.
  const PinholeCamera t0 = rig.camera_at(0, 0);
  EXPECT_NE(perturb_camera(t0, 0, deg, mm, 11).t, perturb_camera(t0, 1, deg, mm, 11).t);
  EXPECT_NE(perturb_camera(t0, 0, deg, mm, 11).t, perturb_camera(t0, 0, deg, mm, 12).t);
}

// What a pose error costs the samples, on the noise-free capture (1400 px focal length at
// 0.5 m): the reflectance error against the truth grows with the error. Measured: median
// 0.0004 (none), 0.0097 (0.02 deg + 0.1 mm), 0.097 (0.2 deg + 1 mm).
TEST(Resample, CameraErrorDegradesTheSamples) {
  const Fixture& fx = fixture();
  std::vector<double> medians;
  for (double scale : {0.0, 0.1, 1.0}) {
    ResampleOptions o;
    o.progress = false;
    o.texels.atlas_resolution = 48;
    o.min_cos = 0.35;
    o.camera_error_deg = 0.2 * scale;
    o.camera_error_mm = 1.0 * scale;
    const std::string out = (fx.dir / ("samples_camerr_" + std::to_string(scale) + ".bin")).string();
    resample_capture(fx.capture, out, o);
    medians.push_back(median(reflectance_errors(out)));
    EXPECT_EQ(fit::read_samples(out).header.at("camera_error").at("deg").get<double>(), o.camera_error_deg);
  }
  RecordProperty("median_relative_errors", std::to_string(medians[0]) + " " + std::to_string(medians[1]) + " " +
                                               std::to_string(medians[2]));
  EXPECT_LT(medians[0], 1e-3);
  EXPECT_GT(medians[1], 3 * medians[0]);
  EXPECT_GT(medians[2], 3 * medians[1]);
  ResampleOptions bad;
  bad.progress = false;
  bad.camera_error_deg = -1;
  EXPECT_THROW(resample_capture(fx.capture, (fx.dir / "bad.bin").string(), bad), Error);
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
    test::record_capture_file(nan, capture_image_name({0, 1, 1, 2}), write_exr(p, img.width, img.height, img.channels, img.pixels));
    expect_error(nan, "NaN");
  }
  fs::path size = broken("size");
  {
    std::string p = (size / capture_image_name({0, 0, 0, 0})).string();
    test::record_capture_file(size, capture_image_name({0, 0, 0, 0}), write_exr(p, 10, 10, {"R", "G", "B"}, std::vector<float>(300, 0.f)));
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

// Each sample's sigma (the 4 x 4 pixels' residual from a quadratic) predicts its error against
// the true BRDF: on a glossy ball (a lobe of n = 300, whose highlight spans a few pixels) under
// point lamps at 4 samples per pixel, the samples in bins of their sigma's quantile have RMS
// error / RMS sigma within a factor of 3 of 1 in every bin, and the largest sigmas mark the
// largest errors.
TEST(Resample, SigmaPredictsTheSampleError) {
  const fs::path dir = test::temp_dir("resample_sigma");
  const double c = std::pow(0.4 * 302 / (2 * test::kPi), 1.0 / 300);
  const json glossy = {{"rho_d", {0.3, 0.25, 0.2}}, {"lobes", {{{"C", {-c, -c, c}}, {"n", 300.0}}}}};
  const std::string scene = (dir / "glossy.gltf").string();
  test::write_gltf(scene, {test::uv_sphere_mesh(kCentre, kRadius, 96, 192)}, {glossy});
  json j = test::default_rig_json();
  j["turntable"]["angles_deg"] = {0, 90, 180, 270};
  j["cameras"]["elevations_deg"] = {20, 50};
  j["cameras"]["intrinsics"] = {{"width", 400}, {"height", 300}, {"fx", 1400}, {"fy", 1400}, {"cx", 199.5}, {"cy", 149.5}};
  j["lamps"]["arm_angles_deg"] = {45, 225};
  j["lamps"]["elevations_deg"] = {10, 30, 50, 70};
  j["held_out"] = json::array();
  j["render"]["spp"] = 4;
  CaptureOptions co;
  co.out_dir = (dir / "capture").string();
  co.progress = false;
  render_capture(scene, Rig::from_json(j, "scenes/rig_default.json"), co);
  ResampleOptions o;
  o.progress = false;
  o.texels.atlas_resolution = 64;
  const std::string out = (dir / "samples.bin").string();
  resample_capture(co.out_dir, out, o);
  const fit::SamplesFile f = fit::read_samples(out);
  ASSERT_TRUE(f.has_sigma());
  auto sc = Scene::load_gltf(scene);
  const Lafortune brdf = sc->materials()[0].at({0.5, 0.5}).lafortune;
  std::vector<std::pair<double, double>> sigma_error;  // (sigma, error of the channels' mean)
  for (const fit::TexelRecord& t : f.texels) {
    if (t.uv[1] < 0.1 || t.uv[1] > 0.9) continue;  // the UV poles (see reflectance_errors)
    for (uint64_t k = t.first; k < t.first + t.count; ++k) {
      const fit::SampleRecord& s = f.samples[k];
      ASSERT_TRUE(std::isfinite(s.sigma) && s.sigma >= 0);
      const Vec3 truth = brdf.eval(glm::normalize(Vec3(s.wi[0], s.wi[1], s.wi[2])), glm::normalize(Vec3(s.wo[0], s.wo[1], s.wo[2])));
      sigma_error.push_back({s.sigma, (s.rgb[0] + s.rgb[1] + s.rgb[2] - truth.x - truth.y - truth.z) / 3});
    }
  }
  ASSERT_GT(sigma_error.size(), 5000u);
  std::sort(sigma_error.begin(), sigma_error.end());
  const double edges[] = {0, 0.5, 0.9, 0.99, 1};
  std::vector<double> rms_error;
  for (int b = 0; b < 4; ++b) {
    const size_t lo = size_t(edges[b] * double(sigma_error.size())), hi = size_t(edges[b + 1] * double(sigma_error.size()));
    double ss = 0, se = 0;
    for (size_t k = lo; k < hi; ++k) {
      ss += sigma_error[k].first * sigma_error[k].first;
      se += sigma_error[k].second * sigma_error[k].second;
    }
    const double ratio = std::sqrt(se / ss);
    RecordProperty("ratio_bin_" + std::to_string(b), std::to_string(ratio));
    EXPECT_GT(ratio, 1.0 / 3) << "sigma quantiles " << edges[b] << "-" << edges[b + 1];
    EXPECT_LT(ratio, 3.0) << "sigma quantiles " << edges[b] << "-" << edges[b + 1];
    rms_error.push_back(std::sqrt(se / double(hi - lo)));
  }
  EXPECT_GT(rms_error[3], 10 * rms_error[0]) << "the largest sigmas do not mark the largest errors";
}

namespace {

// A flat square of side `size` at height y, cut into k x k cells of two triangles each,
// facing +Y (or -Y when `down`).
Mesh grid_plane(double size, int k, double y, bool down = false) {
  Mesh m;
  m.name = down ? "underside" : "topside";
  for (int j = 0; j <= k; ++j)
    for (int i = 0; i <= k; ++i) {
      m.positions.push_back({float(size * (double(i) / k - 0.5)), float(y), float(size * (double(j) / k - 0.5))});
      m.normals.push_back({0, down ? -1.f : 1.f, 0});
    }
  auto id = [&](int i, int j) { return uint32_t(j * (k + 1) + i); };
  for (int j = 0; j < k; ++j)
    for (int i = 0; i < k; ++i) {
      const uint32_t a = id(i, j), b = id(i + 1, j), c = id(i + 1, j + 1), d = id(i, j + 1);
      // counter-clockwise seen from +Y is (a, c, b); the flipped winding faces -Y
      if (down)
        m.indices.insert(m.indices.end(), {a, b, c, a, c, d});
      else
        m.indices.insert(m.indices.end(), {a, c, b, a, d, c});
    }
  return m;
}

std::vector<Texel> patch_texels(std::vector<Mesh> meshes, double h) {
  std::vector<MaterialField> mats(meshes.size(), MaterialField::lambert(Vec3(0.5), "grey"));
  for (size_t i = 0; i < meshes.size(); ++i) meshes[i].material = int(i);
  auto scene = Scene::from_meshes(std::move(meshes), std::move(mats), "patches");
  TexelOptions o;
  o.patch_texel_size = h;
  return make_texels(*scene, o);
}

}  // namespace

namespace {
// A roof over [-1, 1] cm in x and z: two planes meeting at the ridge x = 0, each tilted
// 10 deg (their normals 20 deg apart), as two halves of k x k quads whose ridge vertices
// are duplicated (same positions). Flat: no vertex normals (flat shading). Hard: each half's
// vertices carry its face normal. Smooth: the ridge vertices carry the mean normal (up).
enum class RoofShading { flat, hard, smooth };
Mesh roof(RoofShading shading, int k) {
  const double tilt = 10 * std::numbers::pi / 180, half = 0.01;
  Mesh m;
  m.name = "roof";
  for (int side : {-1, 1}) {
    const uint32_t base = uint32_t(m.positions.size());
    const glm::vec3 face = glm::normalize(glm::vec3(float(side * std::tan(tilt)), 1.f, 0.f));
    for (int j = 0; j <= k; ++j)
      for (int i = 0; i <= k; ++i) {
        // x from the ridge outwards on this side; y falls away from it.
        const double x = side * half * double(i) / k, z = half * (2.0 * j / k - 1);
        m.positions.push_back({float(x), float(-std::abs(x) * std::tan(tilt)), float(z)});
        if (shading == RoofShading::hard) m.normals.push_back(face);
        if (shading == RoofShading::smooth) m.normals.push_back(i == 0 ? glm::vec3(0, 1, 0) : face);
      }
    auto id = [&](int i, int j) { return base + uint32_t(j * (k + 1) + i); };
    for (int j = 0; j < k; ++j)
      for (int i = 0; i < k; ++i) {
        const uint32_t a = id(i, j), b = id(i + 1, j), c = id(i + 1, j + 1), d = id(i, j + 1);
        // counter-clockwise seen from above: on the -x side i runs towards -x, which mirrors it
        if (side > 0) m.indices.insert(m.indices.end(), {a, c, b, a, d, c});
        else m.indices.insert(m.indices.end(), {a, b, c, a, c, d});
      }
  }
  return m;
}
}  // namespace

// Creases (normal_jumps): on the flat-shaded and on the hard-edged roof every texel within
// the radius of the ridge records the 20 deg between the two planes' normals, every other
// texel 0; on the smooth-shaded roof no texel records a jump.
TEST(Resample, CreasesAreWhereTheShadingNormalJumps) {
  const double radius = 1.5e-3, h = 1e-3;
  for (const RoofShading shading : {RoofShading::flat, RoofShading::hard, RoofShading::smooth}) {
    std::vector<Mesh> meshes{roof(shading, 8)};
    auto scene = Scene::from_meshes(std::move(meshes), {MaterialField::lambert(Vec3(0.5), "grey")}, "roof");
    TexelOptions o;
    o.patch_texel_size = h;
    const std::vector<Texel> texels = make_texels(*scene, o);
    const std::vector<double> jumps = normal_jumps(*scene, texels, radius);
    ASSERT_EQ(jumps.size(), texels.size());
    size_t near = 0, far = 0;
    for (size_t i = 0; i < texels.size(); ++i) {
      // The distance to the ridge line, in the plane of the texel's half.
      const double d = std::abs(texels[i].position.x) / std::cos(10 * std::numbers::pi / 180);
      if (shading == RoofShading::smooth) {
        EXPECT_EQ(jumps[i], 0.0) << "texel " << i;
      } else if (d < radius - 1e-6) {
        EXPECT_NEAR(jumps[i], 20.0, 1e-3) << "texel " << i << " at " << d * 1e3 << " mm";
        ++near;
      } else if (d > radius + 1e-6) {
        EXPECT_EQ(jumps[i], 0.0) << "texel " << i << " at " << d * 1e3 << " mm";
        ++far;
      }
    }
    if (shading != RoofShading::smooth) {
      EXPECT_GE(near, 20u);
      EXPECT_GE(far, 100u);
    }
  }
}

// Triangles smaller than a patch share texels: on a finely meshed plane (triangles of
// 0.08 mm^2, 1 mm patches) the texels come out one per about 1 mm^2 (the thinning radius's
// packing), every triangle's centroid lies within the thinning distance of a texel, and no two
// texels are closer than it.
TEST(Resample, SmallTrianglesShareTexelsAboutOnePerPatch) {
  const double size = 0.04, h = 1e-3;
  const int k = 100;
  const Mesh plane = grid_plane(size, k, 0.0);
  const std::vector<Texel> texels = patch_texels({plane}, h);
  const double per_patch = double(texels.size()) * h * h / (size * size);
  std::printf("texels per patch area (h^2) on the fine plane: %.3f\n", per_patch);
  EXPECT_GT(per_patch, 0.85) << texels.size() << " texels";
  EXPECT_LT(per_patch, 1.18) << texels.size() << " texels";
  double closest = 1;
  for (size_t i = 0; i < texels.size(); ++i) {
    EXPECT_NEAR(texels[i].ng.y, 1.0, 1e-6);
    EXPECT_EQ(texels[i].id, i);
    for (size_t j = i + 1; j < texels.size(); ++j) closest = std::min(closest, glm::length(texels[i].position - texels[j].position));
  }
  EXPECT_GE(closest, 0.87 * h);
  double farthest = 0;
  for (size_t t = 0; t < plane.triangle_count(); ++t) {
    const Vec3 c = (Vec3(plane.positions[plane.indices[3 * t]]) + Vec3(plane.positions[plane.indices[3 * t + 1]]) +
                    Vec3(plane.positions[plane.indices[3 * t + 2]])) / 3.0;
    double near = 1;
    for (const Texel& x : texels) near = std::min(near, glm::length(x.position - c));
    farthest = std::max(farthest, near);
  }
  EXPECT_LT(farthest, 0.87 * h);
  // Deterministic: the same mesh gives the same texels.
  const std::vector<Texel> again = patch_texels({plane}, h);
  ASSERT_EQ(again.size(), texels.size());
  for (size_t i = 0; i < texels.size(); ++i) EXPECT_EQ(again[i].position, texels[i].position);
}

// The two sides of a thin shell (one mesh, its sides 0.1 mm apart and facing away from each
// other) do not share texels: each side keeps as many as it has alone, facing its own way.
TEST(Resample, ThinShellSidesKeepTheirOwnTexels) {
  const double size = 0.02, h = 1e-3;
  const size_t alone = patch_texels({grid_plane(size, 50, 0.0)}, h).size();
  Mesh shell = grid_plane(size, 50, 0.0);
  const Mesh under = grid_plane(size, 50, -1e-4, true);
  const uint32_t offset = uint32_t(shell.positions.size());
  shell.positions.insert(shell.positions.end(), under.positions.begin(), under.positions.end());
  shell.normals.insert(shell.normals.end(), under.normals.begin(), under.normals.end());
  for (uint32_t i : under.indices) shell.indices.push_back(i + offset);
  const std::vector<Texel> both = patch_texels({shell}, h);
  size_t up = 0, down = 0;
  for (const Texel& t : both) {
    if (t.ng.y > 0.99) ++up;
    else if (t.ng.y < -0.99) ++down;
    else ADD_FAILURE() << "a texel facing neither side: ng.y = " << t.ng.y;
  }
  EXPECT_EQ(up, alone);
  EXPECT_EQ(down, alone);
  EXPECT_EQ(both.size(), 2 * alone);
}

// Triangles larger than a patch are cut into n x n sub-triangles, n = ceil(sqrt(area) / h),
// one texel at each sub-triangle's centroid, inside its own triangle.
TEST(Resample, LargeTrianglesAreCutIntoPatches) {
  const double size = 0.01, h = 1e-3;  // two triangles of 50 mm^2: n = ceil(7.07) = 8
  const std::vector<Texel> texels = patch_texels({grid_plane(size, 1, 0.0)}, h);
  ASSERT_EQ(texels.size(), 2u * 8 * 8);
  for (const Texel& t : texels) {
    EXPECT_GT(t.bary_u, 0);
    EXPECT_GT(t.bary_v, 0);
    EXPECT_LT(t.bary_u + t.bary_v, 1);
    EXPECT_LE(std::abs(t.position.x), size / 2);
    EXPECT_LE(std::abs(t.position.z), size / 2);
  }
}

// `--atlas auto`: metres per UV unit over the texel width, rounded up. A 4 cm plane mapped onto
// half the UV square (0.5 x 0.5) is 8 cm per UV unit: 1 mm texels need 80 per unit, 0.3 mm
// ceil(266.7) = 267. A sphere whose UVs are (phi / 2 pi, theta / pi) covers the UV square but
// for half of each pole's row (its pole triangles): sqrt(4 pi / (1 - 1 / n_theta)) r per unit,
// up to its tessellation's area. No UVs: the atlas is not used (1).
TEST(Resample, AutoAtlasMakesTexelsTheGivenWidth) {
  Mesh plane = test::plane_mesh(0.04);
  plane.uvs = {{0, 0}, {0.5f, 0}, {0.5f, 0.5f}, {0, 0.5f}};
  const auto grey = MaterialField::lambert(Vec3(0.5), "grey");
  const auto flat = test::single_mesh_scene(plane, grey);
  EXPECT_EQ(auto_atlas_resolution(*flat, 1e-3), 80);
  EXPECT_EQ(auto_atlas_resolution(*flat, 3e-4), 267);
  const double r = 0.03;
  const auto ball = test::single_mesh_scene(test::uv_sphere_mesh(Vec3(0), r, 64, 128), grey);
  const double expected = std::sqrt(4 * test::kPi / (1 - 1.0 / 64)) * r / 1e-3;  // 107.2, rounded up
  EXPECT_NEAR(auto_atlas_resolution(*ball, 1e-3), expected, 1.0);
  plane.uvs.clear();
  EXPECT_EQ(auto_atlas_resolution(*test::single_mesh_scene(plane, grey), 1e-3), 1);
}

// `--atlas auto` through the resampler: the atlas of texels two pixel footprints wide at the
// nearest camera (its distance to the scene's bounding-box centre over fx), recorded in the
// samples header (which the evaluation's texel maps read) while resample_options keeps the
// request (0).
TEST(Resample, AutoAtlasIsRecordedInTheSamplesHeader) {
  const Fixture& fx = fixture();
  const std::string out = (fx.dir / "samples_auto.bin").string();
  ResampleOptions o;
  o.progress = false;
  o.texels.atlas_resolution = 0;
  resample_capture(fx.capture, out, o);
  const fit::SamplesFile f = fit::read_samples(out);
  const auto scene = Scene::load_gltf(fx.scene);
  const Vec3 centre = 0.5 * (scene->bounds_min() + scene->bounds_max());
  double m_per_pixel = 1e9;
  for (const auto& [view, cam] : resampling_cameras(fx.capture, o))
    m_per_pixel = std::min(m_per_pixel, glm::length(cam.center() - centre) / cam.K.fx);
  const int expected = auto_atlas_resolution(*scene, 2 * m_per_pixel);
  std::printf("auto atlas: %d (texel %.3g mm)\n", expected, 2e3 * m_per_pixel);
  EXPECT_GT(expected, 8);
  EXPECT_EQ(f.header["texels"]["atlas_resolution"].get<int>(), expected);
  EXPECT_EQ(f.header["resample_options"]["atlas_resolution"].get<int>(), 0);
}
