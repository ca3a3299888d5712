#pragma once
// Calibration (paper, section 3.3): every camera's extrinsics from the capture's calibration
// session alone (the checker cube on the turntable at known angles, intrinsics known):
// chessboards found by OpenCV's findChessboardCornersSB, their corners (and the outer ring
// against each face's margin) refined to ~0.006 px as intersections of fitted grid lines
// (measure/src/grid_lines.h; docs/calibration.md), correspondences to the cube
// model (each face has its own board size; orientation from the board's handedness and
// square colours, and for boards symmetric under a half turn from the pose of the other
// faces), PnP, and a joint Levenberg-Marquardt refinement over all turntable angles (one
// rigid cube, known angles). Written to CAPTURE/calibration/cameras_estimated.json with the
// errors against the true cameras.
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cider/camera.h"

namespace cider {

struct CameraCalibration {
  int camera = 0;
  bool ok = false;
  std::string problem;          // why it failed, when it did
  glm::dmat3 R_lab{1.0};        // lab frame (turntable at 0) -> camera
  Vec3 t_lab{0.0};
  int images_used = 0, boards = 0, points = 0;
  int boards_rejected = 0;      // detected boards that disagreed with the consensus pose (> 1 px)
  double reprojection_rms_px = 0;
  double corner_error_true_px = 0;  // detected corners against the true camera's projections
  // Against the truth: rotation angle of R_est R_true^T; translation = |t_est - t_true| (the
  // OpenCV translation: the lab origin, at the target, in the camera frame); camera centre
  // distance |C_est - C_true|, larger, as a sideways centre shift traded against a rotation
  // (the camera swinging about the target) barely changes the images.
  double rotation_error_deg = 0, translation_error_mm = 0, center_error_mm = 0;
  double seconds_detect = 0, seconds_refine = 0, seconds_pose = 0;  // this camera's stages
};

struct CalibrationReport {
  std::vector<CameraCalibration> cameras;
  double seconds = 0;  // wall time
  // Thread time of the stages, summed over the cameras: findChessboardCornersSB, the
  // grid-line refinement (flat field, edge points, lines, outer ring), consensus and poses.
  double seconds_detect = 0, seconds_refine = 0, seconds_pose = 0;
  std::string path;  // cameras_estimated.json
  // A camera failed and `path` held earlier estimates of every camera: those are kept (a
  // failed calibration never replaces a good one) and this run's are not written.
  bool kept_earlier = false;
};

// `min_points`: a camera whose images show fewer corners fails with a message.
CalibrationReport calibrate_capture(const std::string& capture_dir, int min_points = 40);

// The estimated camera of a capture view, from cameras_estimated.json (resampling with
// --cameras estimated).
std::map<int, PinholeCamera> load_estimated_views(const std::string& capture_dir);  // by view index

}  // namespace cider
