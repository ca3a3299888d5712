#pragma once
// From LDR brackets back to linear radiance (paper, section 3.3: the response curve and the
// HDR image from several exposures, white balance from a colour chart; docs/sensor.md).
//
// Response: Debevec and Malik 1997. With g(z) = ln f^-1(z) (f: the camera response) and
// E_i the exposure of pixel i, every observation z_ij at exposure time t_j satisfies
// g(z_ij) = ln E_i + ln t_j. Least squares over the sampled pixels, weighted by the hat
// w(z) = min(z, z_max - z) + 1 (trusting mid-range codes), plus lambda sum_z w(z) g''(z)^2
// for smoothness and g(z_mid) = 0 for the free scale; solved sparse (Eigen), for 8- and
// 12-bit codes alike (OpenCV's versions take 8-bit images only). One curve per channel.
//
// Merge: ln E = sum_j w(z_j) (g(z_j) - ln t_j) / sum_j w(z_j). A pixel saturated in every
// exposure has no estimate (reported, never a silently clipped value).
//
// White balance: the merged values M_c are the radiance times an unknown gain per channel
// (the camera's colour gain times the response's free scale). A colour chart of known
// reflectances under a known lamp has known radiance L_p = rho_p E_p / pi per patch;
// G_c = sum_p M_pc L_pc / sum_p L_pc^2 (least squares through the origin).
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "cider/frame.h"
#include "cider/ldr.h"

namespace cider {

struct RecoveredResponse {
  int bits = 8;
  std::vector<double> g;  // g[z] = ln f^-1(z) + c, z = 0 .. 2^bits - 1
  double exposure(int z) const { return std::exp(g[size_t(z)]); }  // f^-1(z), up to the free scale
};

// `codes[j][i]`: pixel i's code at exposure j (one channel), `times[j]` increasing.
// Pixels are chosen by the caller (e.g. spread over the code range; several channels may be
// pooled when they share the response). g lives on min(2^bits, 256) knots (interpolated
// linearly for 12 bits). lambda: smoothness (100: measured best on the tests' brackets).
RecoveredResponse recover_response(const std::vector<std::vector<uint16_t>>& codes, const std::vector<double>& times,
                                   int bits, double lambda = 100.0);

// The recovered response's shape against a known curve, as the tests and the calibration
// report score it: |(E(z) / E(z_ref)) / (x(z) / x(z_ref)) - 1| for every code z whose true
// exposure x(z) = truth^-1(z / z_max) is in [0.01, 0.95], z_ref the code of x = 0.5
// (the response is known up to a scale). Sorted ascending.
std::vector<double> response_shape_errors(const RecoveredResponse& r, const ResponseCurve& truth);

struct MergedImage {
  int width = 0, height = 0;
  std::vector<float> rgb;      // merged exposure per channel (radiance x unknown gain)
  size_t saturated = 0;        // pixel channels saturated in every exposure (set to the
                               // largest finite estimate of the image, and counted)
  std::vector<uint8_t> saturated_mask;  // per pixel: 1 when any channel is (hdr/ images carry
                                        // it as channel "saturated"; resampling drops those)
};
// brackets[j]: interleaved RGB codes at times[j]; responses: one per channel.
MergedImage merge_brackets(const std::vector<std::vector<uint16_t>>& brackets, const std::vector<double>& times,
                           const std::array<RecoveredResponse, 3>& responses, int width, int height);

// Per-channel gain G (M = G L) from patches' merged values and their expected radiance.
Vec3 chart_gains(const std::vector<Vec3>& measured, const std::vector<Vec3>& expected);

// The calibration stage for a capture with the LDR sensor (manifest "ldr"): per camera, the
// response from its brackets (chart and object captures, channels pooled), the colour gains
// from its chart image, then every capture merged and divided by the gains into
// CAPTURE/hdr/ (what resampling reads). Existing hdr images are kept (resumable). Writes
// CAPTURE/calibration/sensor_calibration.json with the errors against the true sensor
// (response shape, gain ratios, and the merged radiance against the true images/).
struct SensorCalibration {
  struct Camera {
    int camera = 0;
    double response_median_error = 0, response_worst_error = 0;  // shape of f^-1, x in [0.01, 0.95]
    Vec3 gains{0.0};                                              // G (merged units per radiance)
    double gain_ratio_error = 0;                                  // max |(G_r/G_g)/(g_r/g_g) - 1|, same for b
    // hdr against images/, well-exposed object pixels of the images merged in this run; NaN
    // when every image was kept from an earlier run (nothing measured)
    double radiance_median_error = 0;
    size_t saturated = 0;                                         // pixel channels saturated in every exposure
  };
  std::vector<Camera> cameras;
  int merged = 0, kept = 0;
  double seconds = 0;
  std::string path;
};
SensorCalibration calibrate_sensor(const std::string& capture_dir, bool progress = true);

}  // namespace cider
