// Calibration from the rendered calibration session: every camera's pose against the truth,
// with and without sensor noise; a camera that does not see the target fails clearly; and
// resampling with the estimated cameras.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <numbers>
#include <nlohmann/json.hpp>

#include "cider/calibrate.h"
#include "cider/capture.h"
#include "cider/error.h"
#include "cider/files.h"
#include "cider/hdr.h"
#include "cider/image_io.h"
#include "cider/resample.h"
#include "test_util.h"

using namespace cider;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {
// A capture of `rig` with only one view of the object rendered (calibration needs none).
std::string capture(const std::string& name, const Rig& rig) {
  fs::path dir = test::temp_dir(name);
  CaptureOptions o;
  o.out_dir = (dir / "capture").string();
  o.progress = false;
  o.only_views = {0};
  render_capture("scenes/figurine.gltf", rig, o);
  return o.out_dir;
}

// Every camera calibrated, within these bounds against the truth.
struct Bounds {
  double reprojection_px, corner_px, rotation_deg, translation_mm, center_mm;
};
void expect_within(const CalibrationReport& r, const Bounds& b) {
  for (const CameraCalibration& c : r.cameras) {
    ASSERT_TRUE(c.ok) << c.problem;
    EXPECT_LT(c.reprojection_rms_px, b.reprojection_px) << "camera " << c.camera;
    EXPECT_LT(c.corner_error_true_px, b.corner_px) << "camera " << c.camera;
    EXPECT_LT(c.rotation_error_deg, b.rotation_deg) << "camera " << c.camera;
    EXPECT_LT(c.translation_error_mm, b.translation_mm) << "camera " << c.camera;
    EXPECT_LT(c.center_error_mm, b.center_mm) << "camera " << c.camera;
  }
}

// The default rig, with or without its sensor noise.
std::string capture(const std::string& name, bool noise) {
  Rig rig = Rig::load("scenes/rig_default.json");
  rig.sensor.enabled = noise;
  return capture(name, rig);
}
}  // namespace

// Issue 4's targets on the default rig (320 x 240, the 8 cm cube at 0.5 m: a square is
// ~10 px; 64 spp): rotation below 0.01 deg, translation below 0.05 mm, reprojection RMS below
// 0.05 px. Measured (docs/calibration.md, render seeds 1 and 2): reprojection 0.005-0.006 px,
// corners against the true projections 0.005-0.006 px, rotation 0.0004-0.0034 deg,
// translation 0.001-0.010 mm, camera centre 0.004-0.028 mm.
//
// The same capture holds a board of camera 4 that the detector orients wrongly (a joint fit
// through it ends 36 deg and 315 mm off with 24 px RMS, which looks like a success); the
// consensus over single-board poses must reject it.
TEST(Calibrate, NoiseFreeRendersGiveThePosesAndABadBoardIsRejected) {
  std::string cap = capture("calib", false);
  CalibrationReport r = calibrate_capture(cap);
  ASSERT_EQ(r.cameras.size(), 6u);
  expect_within(r, {0.015, 0.015, 0.01, 0.05, 0.08});  // the targets: 0.05 px, 0.01 deg, 0.05 mm
  int rejected = 0;
  for (const CameraCalibration& c : r.cameras) {
    EXPECT_GE(c.points, 200);
    rejected += c.boards_rejected;
  }
  EXPECT_GE(rejected, 1);  // the case the consensus exists for is still in the data
  EXPECT_TRUE(fs::exists(r.path));
}

// With the rig's Poisson-Gaussian sensor noise on the calibration images (4000 e- per unit,
// 3 e- read noise): corners 0.010-0.017 px against the truth, rotation 0.0012-0.0047 deg,
// translation 0.006-0.020 mm, camera centre 0.013-0.038 mm (docs/calibration.md).
TEST(Calibrate, DegradesGracefullyWithSensorNoise) {
  const Rig rig = Rig::load("scenes/rig_default.json");
  const std::string cap = capture("calib_noise", true);
  CalibrationReport r = calibrate_capture(cap);
  expect_within(r, {0.04, 0.04, 0.02, 0.06, 0.15});
  // The noise reached the calibration images: the image corners show black background, where
  // only the read noise remains, clipped at 0 (a half-normal: mean sigma sqrt(2/pi), half of
  // the values exactly 0). 4 x 16 x 16 x 3 values: the mean is known to ~5%.
  ExrImage noisy = read_exr((fs::path(cap) / "calibration" / "t00_c00.exr").string());
  double sum = 0;
  int zeros = 0, n = 0;
  for (int cy : {0, noisy.height - 16})
    for (int cx : {0, noisy.width - 16})
      for (int y = cy; y < cy + 16; ++y)
        for (int x = cx; x < cx + 16; ++x)
          for (int ch = 0; ch < 3; ++ch, ++n) {
            const float v = noisy.pixels[(size_t(y) * noisy.width + x) * noisy.channels.size() + ch];
            sum += v;
            zeros += v == 0.0f;
          }
  const double expected = rig.sensor.read_noise_e * std::sqrt(2 / std::numbers::pi) / 2 / rig.sensor.gain_e_per_unit;
  EXPECT_NEAR(sum / n, expected, 0.2 * expected);
  EXPECT_NEAR(double(zeros) / n, 0.5, 0.1);
}

// Only failure is checked: 16 spp (a quarter of the rig's) are enough for the other cameras.
TEST(Calibrate, ACameraThatDoesNotSeeTheTargetFailsClearly) {
  Rig rig = Rig::load("scenes/rig_default.json");
  rig.calibration_spp = 16;
  std::string cap = capture("calib_blind", rig);
  json m = load_manifest(cap);
  for (const json& im : m["calibration"]["images"])
    if (im["camera"] == 3) {
      std::string p = (fs::path(cap) / im["image"].get<std::string>()).string();
      ExrImage img = read_exr(p);
      std::fill(img.pixels.begin(), img.pixels.end(), 0.0f);  // the target is not in view
      test::record_capture_file(cap, im["image"].get<std::string>(), write_exr(p, img.width, img.height, img.channels, img.pixels));
    }
  CalibrationReport r = calibrate_capture(cap);
  EXPECT_FALSE(r.cameras[3].ok);
  EXPECT_NE(r.cameras[3].problem.find("camera 3"), std::string::npos);
  EXPECT_NE(r.cameras[3].problem.find("not seen well enough"), std::string::npos);
  EXPECT_TRUE(r.cameras[2].ok);
  // The estimates file lists no view of the failed camera, so resampling with estimated
  // cameras cannot silently use a wrong pose for it.
  auto views = load_estimated_views(cap);
  EXPECT_FALSE(views.empty());
  json m2 = load_manifest(cap);
  for (const json& v : m2["views"]) {
    if (v["camera"] == 3) {
      EXPECT_EQ(views.count(v["view"].get<int>()), 0u);
    }
  }
}

// An LDR rig records the calibration session as brackets too, and the poses come from
// their merge with the recovered response (calibration/hdr/), not from the true radiance.
// Measured (8-bit, the rig's response, gains and 5 exposures): corners 0.011-0.015 px,
// rotation 0.0014-0.0069 deg, translation 0.002-0.018 mm, camera centre 0.004-0.058 mm.
TEST(Calibrate, AnLdrRigCalibratesFromItsBrackets) {
  Rig rig = Rig::load("scenes/rig_default.json");
  rig.ldr.enabled = true;
  const std::string cap = capture("calib_ldr", rig);
  // Before the sensor calibration the merged images do not exist: a clear error.
  try {
    calibrate_capture(cap);
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("must be merged first"), std::string::npos) << e.what();
  }
  calibrate_sensor(cap, false);
  // What the poses see is the camera's record: quantised, noisy, white-balanced back.
  const ExrImage merged = read_exr((fs::path(cap) / "calibration" / "hdr" / "t00_c00.exr").string());
  const ExrImage truth = read_exr((fs::path(cap) / "calibration" / "t00_c00.exr").string());
  double rel = 0;
  size_t n = 0;
  for (size_t p = 0; p < size_t(truth.width) * truth.height; ++p) {
    const double t = truth.pixels[3 * p + 1], m = merged.pixels[4 * p + 1];
    if (t > 0.05) rel += std::abs(m / t - 1), ++n;
  }
  ASSERT_GT(n, 1000u);
  EXPECT_GT(rel / double(n), 1e-3);
  EXPECT_LT(rel / double(n), 0.05);
  CalibrationReport r = calibrate_capture(cap);
  expect_within(r, {0.03, 0.03, 0.02, 0.05, 0.15});
}

// A failing calibration (here: more corners asked for than the images show) never replaces
// estimates in which every camera was calibrated; over estimates with a failed camera it writes.
TEST(Calibrate, AFailedRunKeepsGoodEarlierEstimates) {
  Rig rig = Rig::load("scenes/rig_default.json");
  rig.camera_elevations = {35.0 * M_PI / 180};
  rig.calibration_turntable_angles = {0.0};
  rig.held_out.clear();
  const std::string cap = capture("calib_keep", rig);
  const std::string path = (fs::path(cap) / "calibration" / "cameras_estimated.json").string();
  const CalibrationReport good = calibrate_capture(cap);
  ASSERT_TRUE(good.cameras.at(0).ok) << good.cameras.at(0).problem;
  const std::string before = read_file(path);
  const CalibrationReport failed = calibrate_capture(cap, 1000000);
  EXPECT_FALSE(failed.cameras.at(0).ok);
  EXPECT_TRUE(failed.kept_earlier);
  EXPECT_TRUE(read_file(path) == before);
  // Earlier estimates that are themselves a failure are replaced.
  nlohmann::json j = nlohmann::json::parse(before);
  j["cameras"][0]["ok"] = false;
  write_file_atomic(path, j.dump(2));
  const CalibrationReport again = calibrate_capture(cap, 1000000);
  EXPECT_FALSE(again.kept_earlier);
  EXPECT_FALSE(nlohmann::json::parse(read_file(path))["cameras"][0]["ok"].get<bool>());
  EXPECT_NE(nlohmann::json::parse(read_file(path))["cameras"][0]["problem"].get<std::string>(), "");
}

// Bad calibration images are clear errors naming the image: missing, NaN pixels.
TEST(Calibrate, MissingOrNaNCalibrationImageIsAClearError) {
  Rig rig = Rig::load("scenes/rig_default.json");
  rig.camera_elevations = {35.0 * M_PI / 180};  // one camera, one angle: the check comes first
  rig.calibration_turntable_angles = {0.0};
  rig.held_out.clear();
  const std::string cap = capture("calib_bad", rig);
  const fs::path image = fs::path(cap) / "calibration" / "t00_c00.exr";
  ExrImage img = read_exr(image.string());
  auto expect_error = [&](const std::string& what) {
    try {
      calibrate_capture(cap);
      FAIL() << "expected an error about " << what;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("t00_c00.exr"), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(what), std::string::npos) << e.what();
    }
  };
  img.pixels[(size_t(7) * img.width + 11) * img.channels.size()] = std::nanf("");
  test::record_capture_file(cap, "calibration/t00_c00.exr", write_exr(image.string(), img.width, img.height, img.channels, img.pixels));
  expect_error("NaN or Inf at pixel (11, 7)");
  fs::remove(image);
  expect_error("t00_c00.exr");
}
