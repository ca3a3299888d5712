#pragma once
// Resampling (paper, section 3.3): every capture projected onto the mesh's texels, turned
// into per-texel BRDF samples (wi, wo in the texel's tangent frame, RGB reflectance) and
// written as a samples file (docs/samples-format.md) for the fitter.
#include <nlohmann/json.hpp>
#include <map>
#include <string>
#include <vector>

#include "cider/camera.h"
#include "cider/capture.h"
#include "cider/image_io.h"
#include "cider/fit/samples_file.h"
#include "cider/scene.h"

namespace cider {

// A point of the surface the rig measures: where it is, and the frame the samples use.
struct Texel {
  uint64_t id = 0;
  int surface_id = -1;
  int prim_id = -1;
  float bary_u = 0, bary_v = 0;  // barycentrics within the triangle (Embree's u, v)
  Vec2 uv{0, 0};
  Vec3 position{0.0};
  Vec3 ng{0, 0, 1};   // geometric normal (ray offsets)
  Frame frame;        // the frame the resampler uses: the mesh's, or a perturbed one (noise)
  Vec3 mesh_normal;   // the mesh's interpolated normal (what a scanner measures)
  Vec3 true_normal;   // the shading normal the renderer used (mesh normal + normal map)
};

struct TexelOptions {
  // Texels per UV unit along u and v, for meshes with UVs; 0 (`--atlas auto`): a texel two
  // pixel footprints wide, 2 d / fx (d: the object's centre's distance to the nearest camera),
  // by auto_atlas_resolution.
  int atlas_resolution = 128;
  // m, the size of the surface patches of meshes without UVs: a texel per about h x h of
  // surface (large triangles cut, small ones sharing a texel); 0: two pixel footprints at the
  // object (its centre's distance to the nearest camera / fx), so a texel covers about 2 x 2
  // pixels of the views that see it.
  double patch_texel_size = 0;
};
// The atlas resolution at which a texel of the UV-mapped meshes is about texel_m wide: their
// world area over their UV area gives metres per UV unit (area-weighted over the triangles),
// divided by texel_m and rounded up. 1 when no mesh has UVs.
int auto_atlas_resolution(const Scene& scene, double texel_m);
// Texels of every surface, in a spatially coherent order (surface, then UV rows / triangles).
std::vector<Texel> make_texels(const Scene& scene, const TexelOptions& o);

struct ResampleOptions {
  TexelOptions texels;
  std::string cameras = "true";   // "true" (the manifest's) or a path to estimated cameras (calibration)
  double min_cos = 0.1;           // drop samples with cos(theta_i) or cos(theta_r) below this (84 deg)
  double saturation = 0;          // drop samples with a pixel channel >= this (0 = the rig's full well, or none)
  bool shadow_boundaries = true;  // drop samples whose pixel footprint is partly shadowed from the lamp
  double normal_noise_deg = 0;    // perturb the normals the resampler uses (study axis); truth is kept
  // Calibration error as a study axis: every camera the resampler uses (true or estimated)
  // turned by exactly this angle and its centre moved by exactly this distance, in directions
  // drawn per rig camera (the same for all its views), seeded; see perturb_camera.
  double camera_error_deg = 0, camera_error_mm = 0;
  uint64_t seed = 1;              // for the normal noise and the camera error directions
  bool include_held_out = false;  // held-out captures are for evaluation, not fitting
  // With the LDR sensor, resample the true radiance (images/) instead of the calibrated
  // merge (hdr/): the reference that shows what the sensor and its calibration cost.
  bool true_radiance = false;
  // At most this many samples per texel (0 = all): a deterministic subset (hash order of
  // texel id and capture, seeded), the sweep's "samples per texel" axis.
  int max_samples = 0;
  bool progress = true;
  // Every option that changes the samples (not `progress`): the identity of a resampling,
  // written into the samples header as "resample_options".
  nlohmann::json to_json() const;
  // The inverse of to_json; throws cider::Error(source, ...) naming a missing or wrong field.
  static ResampleOptions from_json(const nlohmann::json& j, const std::string& source);
  // Throws cider::Error(source, ...) naming the field (and its cider resample option) whose
  // value cannot give samples: atlas < 1, min_cos outside [0, 1), a NaN, a negative noise, ...
  void validate(const std::string& source) const;
};

struct ResampleSummary {
  size_t texels = 0, samples = 0, texels_below_min = 0;
  std::string texel_layout;  // "UV atlas 48 x 48", "surface patches of 1.18 mm", or both
  std::vector<std::string> warnings;  // e.g. more than half the texels without a sample
  std::vector<size_t> histogram;  // samples per texel, bins of 25
  double seconds = 0;
  nlohmann::json stats;
};

// `cam` with a pose error of exactly `deg` (a rotation about a random axis, in the camera
// frame) and `mm` (the centre moved in a random direction), the directions drawn from
// (seed, rig camera index): every view of one rig camera gets the same error in the lab
// frame, as a miscalibrated camera on the arc would.
PinholeCamera perturb_camera(const PinholeCamera& cam, int rig_camera, double deg, double mm, uint64_t seed);

// The camera of each view (by view index) as a resampling with options `o` projects it: the
// manifest's or the calibration's estimate, with the requested camera error.
std::map<int, PinholeCamera> resampling_cameras(const std::string& capture_dir, const ResampleOptions& o);

// A capture's measured image (`cap`, its manifest entry): with the LDR sensor (`ldr`) the
// calibration stage's merge in hdr/, else the radiance in images/. Checked against the
// camera's size and for R, G, B, and against its record (CaptureFiles); its path into
// image_path. Throws cider::Error naming the file.
ExrImage read_measured_image(const CaptureFiles& files, const nlohmann::json& cap, bool ldr, const PinholeCamera& cam,
                             std::string& image_path);

// Reads CAPTURE (manifest, images, scene copy), writes the samples file.
ResampleSummary resample_capture(const std::string& capture_dir, const std::string& samples_path, const ResampleOptions& o);

}  // namespace cider
