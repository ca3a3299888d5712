#pragma once
// Renders every capture of a rig into a capture folder (docs/capture-format.md): the
// contract with every later stage. Work is committed view by view: each image is written
// atomically and recorded (size, hash) in the manifest, so an interrupted run resumes where it
// stopped, and a resumed run checks the records and renders a damaged view again.
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <vector>

#include "cider/rig.h"
#include "cider/scene.h"
#include "cider/shard.h"

namespace cider {

struct CaptureOptions {
  std::string out_dir;
  bool resume = false;  // continue a capture made with the same scene and rig
  bool force = false;   // overwrite a capture made with other settings
  bool progress = true; // progress line on stderr when it is a terminal
  std::vector<int> only_views;  // render only these view indices (empty = all)
  bool calibration = true;      // also render the calibration session (rig.calibration_target)
  // One of N processes rendering the capture together: only the views v with v mod N = I,
  // recorded in shards/render_I_of_N.json and not in the manifest (which the shards never
  // write). A render with --resume and no shard then merges them: it takes the shards'
  // verified views, renders what is missing and the calibration session, and writes the
  // manifest, the same as one process would (docs/pipeline.md).
  Shard shard;
};

struct CaptureSummary {
  int views_rendered = 0, views_skipped = 0, images_written = 0;
  // Views that had files but were rendered again, and why (a damaged or unrecorded file).
  std::vector<std::pair<int, std::string>> views_redone;
  std::vector<std::string> warnings;  // preflight: setups that give a poor result (preflight.h)
  double seconds_load = 0, seconds_render = 0, seconds_write = 0, seconds_total = 0;
  RayCounts rays;
  int views_from_shards = 0;  // a merge: the views the shards rendered
  std::string manifest_path;
};

// Image file of a capture, relative to the capture folder.
std::string capture_image_name(const CaptureId& c);
std::string view_truth_name(int view);
std::string calibration_image_name(int turntable, int camera);
// With the LDR sensor (rig.ldr): bracket k of an image ("images/X.exr" -> "ldr/X_e<k>.png"),
// and the HDR image the calibration stage merges from the brackets ("hdr/X.exr").
std::string bracket_name(const std::string& image_name, int exposure);
std::string hdr_image_name(const std::string& image_name);
// The merged HDR image of a calibration-session image of an LDR capture (cider calibrate).
std::string calibration_hdr_name(const std::string& image_name);
// The colour chart of the LDR calibration session for one camera (turntable angle 0): 24
// Lambertian patches (hdr.h's reflectances, 6 x 4, 15 mm with 4 mm gaps) facing the camera
// at the rig centre, lit by a lamp 5 cm above the camera. The manifest's "chart" section
// records its patches and lamp (docs/sensor.md).
struct ChartPatch {
  Vec3 center, normal, reflectance;
};
std::vector<ChartPatch> chart_patches(const Rig& rig, int camera);

CaptureSummary render_capture(const std::string& scene_path, const Rig& rig, const CaptureOptions& opt);

// A capture's identity (manifest config_hash): the bytes of the scene and of every buffer
// and image it references, the same for the rig's calibration cube, and the rig as used.
// Throws cider::Error naming a missing file.
std::string capture_config_hash(const std::string& scene_path, const Rig& rig);

// Whether a path relative to a capture folder is one of the names cider writes there (render,
// calibrate), or one the ledger of the capture being replaced lists (`listed`: the copies in
// scene/ and calibration/scene/ keep the scene's own names, so only the ledger knows them):
// the only files `render --force` deletes.
bool is_capture_file(const std::string& relative_path, const std::set<std::string>& listed);

// Reads and checks a manifest (format, version); throws cider::Error naming the file.
nlohmann::json load_manifest(const std::string& capture_dir);

// The camera of a manifest view entry (`intrinsics`, `R_world_to_camera`, `t_world_to_camera`);
// `source` names the file for errors.
PinholeCamera camera_from_view(const nlohmann::json& view, const std::string& source);

}  // namespace cider
