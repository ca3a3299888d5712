#pragma once
// Renders every capture of a rig into a capture folder (docs/capture-format.md): the
// contract with every later stage. Work is committed view by view: each image is written
// atomically and recorded (size, hash) in the manifest, so an interrupted run resumes where it
// stopped, and a resumed run checks the records and renders a damaged view again.
#include <nlohmann/json.hpp>
#include <mutex>
#include <set>
#include <string>
#include <vector>

#include "cider/image_io.h"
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

// Reads and checks a manifest: format and version, and every field as strictly as a rig
// file (check_manifest). Throws cider::Error naming the file and the field.
nlohmann::json load_manifest(const std::string& capture_dir);

// What load_manifest checks beyond the format: the rig as Rig::from_json reads a rig file,
// the views, lamps and captures exactly what that rig gives (an entry edited, moved, added or
// deleted after rendering is named with both values), the scene copy and every file record
// inside the folder, and a complete capture's every image and truth layer recorded.
void check_manifest(const nlohmann::json& manifest, const std::string& manifest_path);

// Why the capture in `capture_dir` is not as it was rendered ("" when it is): its manifest
// refused by load_manifest, or the first recorded file that is missing or differs from its
// record (every file is read and hashed: about 0.1 s per 100 MB).
std::string capture_problem(const std::string& capture_dir);

// The files a finished capture recorded (manifest.json's `files`, and for an LDR capture
// calibration/sensor_calibration.json's merged HDR images), through which the stages read its
// images: each is hashed as it is read and refused, naming it, unless it is the recorded file
// (an image edited, swapped or damaged after it was written never reaches a fit).
class CaptureFiles {
 public:
  // The merged images' records are read when the first hdr/ image is (a sensor calibration
  // that merges them again reads only the manifest's).
  CaptureFiles(const std::string& capture_dir, const nlohmann::json& manifest);
  // `relative`: a path as the manifest names it (images/..., truth/..., hdr/...).
  ExrImage exr(const std::string& relative) const;
  std::vector<uint16_t> png_codes(const std::string& relative, int& width, int& height) const;
  std::string path(const std::string& relative) const;

 private:
  FileRecord record(const std::string& relative, std::string& record_file) const;
  std::string dir_;
  FileLedger capture_;
  mutable FileLedger merged_;
  mutable std::once_flag merged_read_;
};

// The camera of a manifest view entry (`intrinsics`, `R_world_to_camera`, `t_world_to_camera`);
// `source` names the file for errors.
PinholeCamera camera_from_view(const nlohmann::json& view, const std::string& source);

}  // namespace cider
