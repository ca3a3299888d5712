// cider calibrate, cider resample.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>

#include "cider/calibrate.h"
#include "cider/capture.h"
#include "cider/error.h"
#include "cider/hdr.h"
#include "cider/resample.h"
#include "commands.h"

namespace cider::cli {
namespace {

void print_sensor_calibration(const SensorCalibration& s) {
  for (const auto& c : s.cameras) {
    char radiance[64] = "not measured (merged by an earlier run)";
    if (std::isfinite(c.radiance_median_error)) std::snprintf(radiance, sizeof radiance, "%.4f", c.radiance_median_error);
    std::printf("sensor camera %d: response shape error median %.4f (worst %.4f), gain ratio error %.4f, HDR "
                "radiance median rel. error %s, %zu saturated pixel channels\n",
                c.camera, c.response_median_error, c.response_worst_error, c.gain_ratio_error, radiance, c.saturated);
  }
  std::printf("sensor: %d HDR images merged (%d kept) -> %s in %.2f s\n", s.merged, s.kept, s.path.c_str(), s.seconds);
}

// The pose table; returns the number of cameras that failed.
int print_pose_calibration(const CalibrationReport& r) {
  std::printf("| camera | images | boards (rejected) | points | reprojection RMS (px) | corner error vs truth (px) | "
              "rotation error (deg) | translation error (mm) | camera centre error (mm) |\n"
              "|---|---|---|---|---|---|---|---|---|\n");
  int failed = 0;
  for (const auto& c : r.cameras) {
    if (!c.ok) {
      std::printf("| %d | failed: %s | | | | | | | |\n", c.camera, c.problem.c_str());
      ++failed;
      continue;
    }
    std::printf("| %d | %d | %d (%d) | %d | %.4f | %.4f | %.5f | %.4f | %.4f |\n", c.camera, c.images_used, c.boards,
                c.boards_rejected, c.points, c.reprojection_rms_px, c.corner_error_true_px, c.rotation_error_deg,
                c.translation_error_mm, c.center_error_mm);
  }
  std::printf("calibrate: %s%s in %.2f s (thread time: detector %.2f s, grid lines %.2f s, poses %.2f s)\n",
              r.kept_earlier ? "not written, kept: " : "", r.path.c_str(), r.seconds, r.seconds_detect, r.seconds_refine,
              r.seconds_pose);
  return failed;
}

}  // namespace

Command add_calibrate(CLI::App& app) {
  struct Args {
    std::string capture;
    int min_points = 40;
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = app.add_subcommand("calibrate", "estimate every camera's pose from the capture's calibration session");
  c->add_option("capture", a->capture, "capture folder (cider render)")->required()->check(CLI::ExistingDirectory);
  c->add_option("--min-points", a->min_points, "fewest board corners a camera must show")->capture_default_str();
  return {c, [a] {
            const nlohmann::json manifest = load_manifest(a->capture);
            if (manifest.contains("ldr")) {
              print_sensor_calibration(calibrate_sensor(a->capture));
              if (!manifest.contains("calibration")) return 0;  // no checker-cube session: poses not estimated
            }
            const CalibrationReport r = calibrate_capture(a->capture, a->min_points);
            const int failed = print_pose_calibration(r);
            if (failed) {
              std::fprintf(stderr, "cider: error: %d camera(s) could not be calibrated (see above)%s\n", failed,
                           r.kept_earlier ? "; the earlier estimates, of every camera, are kept and these not written" : "");
              return 1;
            }
            return 0;
          }};
}

Command add_resample(CLI::App& app) {
  struct Args {
    std::string capture, out;
    ResampleOptions o;
    bool quiet = false, force = false;
  };
  auto a = std::make_shared<Args>();
  ResampleOptions& o = a->o;
  CLI::App* c = app.add_subcommand("resample", "project every capture onto the mesh's texels and write a samples file");
  c->add_option("capture", a->capture, "capture folder (cider render)")->required()->check(CLI::ExistingDirectory);
  c->add_option("--out", a->out, "samples file to write (docs/samples-format.md)")->required();
  c->add_option("--cameras", o.cameras, "true (the manifest's) or estimated (from cider calibrate)")->capture_default_str();
  c->add_option("--atlas", o.texels.atlas_resolution,
                "texels per UV unit along u and v (meshes with UVs); auto (or 0): a texel two pixel footprints wide (not yet validated: docs/fitting.md, Resolution)")
      ->transform(CLI::Transformer(std::map<std::string, std::string>{{"auto", "0"}}))
      ->capture_default_str();
  c->add_option("--patch-texel", o.texels.patch_texel_size, "texel size in m of the surface patches of meshes without UVs (a texel per about M x M; 0: two pixel footprints at the object)")->capture_default_str();
  c->add_option("--min-cos", o.min_cos, "drop samples with cos(theta_i) or cos(theta_r) below this")->capture_default_str();
  c->add_option("--saturation", o.saturation, "drop samples with a pixel value >= this (0: the rig's full well, if any)")->capture_default_str();
  c->add_option("--normal-noise", o.normal_noise_deg, "perturb the normals the resampler uses, degrees (study axis)")->capture_default_str();
  c->add_option("--camera-error-deg", o.camera_error_deg, "turn every camera by exactly this angle, degrees (calibration-error study axis)")->capture_default_str();
  c->add_option("--camera-error-mm", o.camera_error_mm, "move every camera centre by exactly this distance, mm (calibration-error study axis)")->capture_default_str();
  c->add_option("--seed", o.seed, "seed of the normal noise and the camera error directions")->capture_default_str()
      ->check(seed_check());
  c->add_flag("--include-held-out", o.include_held_out, "also sample the held-out captures");
  c->add_option("--max-samples", o.max_samples, "keep at most this many samples per texel (a deterministic subset; 0 = all)")->capture_default_str();
  c->add_flag("--true-radiance", o.true_radiance, "with LDR brackets: resample the true radiance (images/) instead of the calibrated hdr/");
  c->add_flag("--quiet", a->quiet, "no progress line");
  c->add_flag("--force", a->force, "replace an existing samples file");
  return {c, [a] {
            a->o.progress = !a->quiet;
            a->o.validate("cider resample");
            const FolderLock lock = FolderLock::for_file(a->out, "cider resample");
            if (std::filesystem::exists(a->out) && !a->force) throw Error(a->out, "exists; pass --force to replace it");
            const auto s = resample_capture(a->capture, a->out, a->o);
            std::printf("resample: %zu texels, %zu samples (%zu texels with fewer than 20) -> %s in %.2f s\n", s.texels,
                        s.samples, s.texels_below_min, a->out.c_str(), s.seconds);
            for (const std::string& w : s.warnings) std::fprintf(stderr, "resample: warning: %s\n", w.c_str());
            std::printf("resample: samples per texel, bins of 25: ");
            for (size_t b = 0; b < s.histogram.size(); ++b)
              if (s.histogram[b]) std::printf("[%zu-%zu): %zu  ", 25 * b, 25 * b + 25, s.histogram[b]);
            std::printf("\n");
            return 0;
          }};
}

}  // namespace cider::cli
