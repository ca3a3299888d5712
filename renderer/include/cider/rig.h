#pragma once
// The measurement rig (paper, section 3.2): a turntable, an arc of cameras and a rotating
// arm of lamps, described by a JSON file (docs/rig-format.md) that is reused across objects.
//
// Frames: the lab frame has +Y up and the turntable axis along Y through the origin. The
// world frame of every file is the turntable frame: it turns with the object, so the object
// never moves and the cameras and lamps are placed at R_y(-turntable angle) * lab pose.
// Azimuth phi and elevation e give the lab direction (sin phi cos e, sin e, cos phi cos e);
// R_y is right-handed about +Y (it turns +Z towards +X).
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "cider/camera.h"
#include "cider/image_io.h"
#include "cider/integrator.h"
#include "cider/ldr.h"
#include "cider/sensor.h"

namespace cider {

struct CaptureId {
  int turntable = 0, camera = 0, arm = 0, lamp = 0;
};

// A capture is held out when it matches every key a rule sets (-1 = any).
struct HeldOutRule {
  int turntable = -1, camera = -1, arm = -1, lamp = -1;
  bool matches(const CaptureId& c) const;
};

struct Rig {
  std::string name = "rig";
  std::string source;                  // the file it was read from
  double center_height = 0.05;         // m; the arcs are centred on (0, h, 0)
  std::vector<double> turntable_angles;  // rad
  // Camera arc.
  double camera_radius = 0.5;          // m
  double camera_azimuth = 0.0;         // rad, lab frame
  std::vector<double> camera_elevations;  // rad
  Intrinsics intrinsics;
  // Light arm.
  double lamp_arc_radius = 0.6;        // m
  std::vector<double> arm_angles;      // rad, relative to the camera arc's azimuth
  std::vector<double> lamp_elevations; // rad
  std::vector<double> lamp_intensities;  // W/sr, one per lamp
  double lamp_radius = 0.0;            // m, 0 = point lamps
  std::vector<HeldOutRule> held_out;
  // Calibration session (paper 3.3): the target scene (path as written in the file, relative
  // to the rig file) and the turntable angles it is imaged at. Rendered by the calibration stage.
  std::string calibration_scene;
  std::string calibration_scene_path() const;        // calibration_scene resolved next to the rig file
  std::vector<double> calibration_turntable_angles;  // rad
  int calibration_spp = 64;                          // samples per pixel of the calibration images
  RenderSettings render;
  SensorNoise sensor;
  LdrSensor ldr;                       // optional LDR brackets (docs/sensor.md), rig key "ldr"
  bool half_float = false;             // EXR pixel type for captures
  ExrCompression exr_compression = ExrCompression::Rle;

  int view_count() const { return int(turntable_angles.size() * camera_elevations.size()); }
  int lamps_per_view() const { return int(arm_angles.size() * lamp_elevations.size()); }
  int capture_count() const { return view_count() * lamps_per_view(); }

  PinholeCamera camera(int turntable, int camera) const;
  // Camera `camera` with the turntable at an arbitrary angle (rad), e.g. the calibration's.
  PinholeCamera camera_at(double turntable_angle, int camera) const;
  Lamp lamp(int turntable, int arm, int lamp) const;
  // All lamps of one turntable position, in capture order (arm-major).
  std::vector<Lamp> lamps(int turntable) const;
  bool is_held_out(const CaptureId& c) const;

  // Parses a rig file; every error names the file and the field.
  static Rig load(const std::string& path);
  static Rig from_json(const nlohmann::json& j, const std::string& source);
  nlohmann::json to_json() const;  // the rig as it was used (angles in degrees)
  // The rig with fields replaced (a JSON merge patch in the rig file's layout, e.g.
  // {"render": {"spp": 4}}), checked exactly as the file is: a value the file may not hold is
  // refused with the file's message, under `what` (the command line's options).
  Rig with(const nlohmann::json& patch, const std::string& what) const;
};

// The turntable's rotation by `angle` (rad) about +Y (right-handed): a point at x in the
// turntable frame at that angle is at turntable_rotation(angle) x in the lab frame (the
// turntable frame at angle 0).
glm::dmat3 turntable_rotation(double angle);

}  // namespace cider
