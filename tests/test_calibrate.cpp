// Calibration from the rendered calibration session: every camera's pose against the truth,
// with and without sensor noise; a camera that does not see the target fails clearly; and
// resampling with the estimated cameras.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "cider/calibrate.h"
#include "cider/capture.h"
#include "cider/error.h"
#include "cider/image_io.h"
#include "cider/resample.h"
#include "test_util.h"

using namespace cider;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {
// The default rig; only one view of the object is rendered (calibration needs none).
std::string capture(const std::string& name, bool noise, int calibration_spp = 16) {
  fs::path dir = test::temp_dir(name);
  Rig rig = Rig::load("scenes/rig_default.json");
  rig.sensor.enabled = noise;
  rig.calibration_spp = calibration_spp;
  CaptureOptions o;
  o.out_dir = (dir / "capture").string();
  o.progress = false;
  o.only_views = {0};
  render_capture("scenes/figurine.gltf", rig, o);
  return o.out_dir;
}
}  // namespace

// Measured on the default rig (320 x 240, cube of 8 cm at 0.5 m: a square is ~10 px):
// reprojection RMS 0.02-0.05 px, rotation 0.02-0.10 deg, camera centre 0.17-0.83 mm. The
// bounds below hold those with margin; issue 4's targets (0.01 deg, 0.05 mm) are NOT met at
// this resolution (docs/performance.md).
TEST(Calibrate, NoiseFreeRendersGiveThePoses) {
  std::string cap = capture("calib", false);
  CalibrationReport r = calibrate_capture(cap);
  ASSERT_EQ(r.cameras.size(), 6u);
  for (const CameraCalibration& c : r.cameras) {
    ASSERT_TRUE(c.ok) << c.problem;
    EXPECT_LT(c.reprojection_rms_px, 0.08) << "camera " << c.camera;
    EXPECT_LT(c.rotation_error_deg, 0.15) << "camera " << c.camera;
    EXPECT_LT(c.translation_error_mm, 1.2) << "camera " << c.camera;
    EXPECT_GE(c.points, 100);
  }
  EXPECT_TRUE(fs::exists(r.path));
}

// At 64 spp one board of camera 4 is detected in the wrong orientation (session 3: a joint
// fit through it ended 36 deg and 315 mm off with 24 px RMS, reported as a success). The
// consensus over single-board poses rejects it.
TEST(Calibrate, ABoardThatDisagreesIsRejectedNotFitted) {
  std::string cap = capture("calib_spp64", false, 64);
  CalibrationReport r = calibrate_capture(cap);
  int rejected = 0;
  for (const CameraCalibration& c : r.cameras) {
    ASSERT_TRUE(c.ok) << c.problem;
    EXPECT_LT(c.reprojection_rms_px, 0.08) << "camera " << c.camera;
    EXPECT_LT(c.rotation_error_deg, 0.15) << "camera " << c.camera;
    rejected += c.boards_rejected;
  }
  EXPECT_GE(rejected, 1);  // the case this test exists for is still in the data
}

TEST(Calibrate, DegradesGracefullyWithSensorNoise) {
  std::string cap = capture("calib_noise", true);
  CalibrationReport r = calibrate_capture(cap);
  for (const CameraCalibration& c : r.cameras) {
    ASSERT_TRUE(c.ok) << c.problem;
    EXPECT_LT(c.reprojection_rms_px, 0.3) << "camera " << c.camera;
    EXPECT_LT(c.rotation_error_deg, 0.5) << "camera " << c.camera;
    EXPECT_LT(c.translation_error_mm, 5.0) << "camera " << c.camera;
  }
}

TEST(Calibrate, ACameraThatDoesNotSeeTheTargetFailsClearly) {
  std::string cap = capture("calib_blind", false);
  json m = load_manifest(cap);
  for (const json& im : m["calibration"]["images"])
    if (im["camera"] == 3) {
      std::string p = (fs::path(cap) / im["image"].get<std::string>()).string();
      ExrImage img = read_exr(p);
      std::fill(img.pixels.begin(), img.pixels.end(), 0.0f);  // the target is not in view
      write_exr(p, img.width, img.height, img.channels, img.pixels);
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
