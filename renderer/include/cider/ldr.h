#pragma once
// Optional LDR camera simulation (a study axis; docs/sensor.md): what a real rig delivers
// instead of linear HDR radiance. Per camera c and exposure time t_k of a bracket:
//
//   x      = g_c t_k L / L_white                 (normalised exposure; g_c: the camera's RGB gains)
//   e      = Poisson(x W) + Normal(0, sigma_read) (electrons; W = full well)
//   code   = round(f(clamp(e / W, 0, 1)) (2^bits - 1))
//   f(x)   = ((1 + k) x / (x + k))^(1 / gamma)   (the camera response: monotone, f(0) = 0, f(1) = 1)
//
// so a bracket is quantised (8 or 12 bit), noisy, saturated at x = 1, white-balanced wrong
// by g_c and bent by f. The calibration stage recovers f and the HDR radiance from the
// bracket (measure/hdr.h) and g_c from a colour chart. Noise streams are keyed by (seed,
// capture, exposure, pixel): independent of the render and of the thread count.
#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "cider/frame.h"
#include "cider/image_io.h"  // write_png_codes, read_png_codes: the brackets' files

namespace cider {

struct ResponseCurve {
  double gamma = 2.2;
  double knee = 0.5;  // k above: smaller bends the highlights more
  double operator()(double x) const;   // f(x), x in [0, 1]
  double inverse(double y) const;      // f^-1(y), y in [0, 1]
};

struct LdrSensor {
  bool enabled = false;
  int bits = 8;                                      // 8 or 12 (12-bit codes are stored in 16-bit PNG)
  std::vector<double> exposures{1.0 / 64, 1.0 / 16, 1.0 / 4, 1.0};  // relative exposure times
  double white_radiance = 1.0;                       // L_white: radiance reaching x = 1 at t = 1, g = 1
  double full_well_e = 20000;                        // W
  double read_noise_e = 5;                           // sigma_read
  ResponseCurve response;
  std::vector<Vec3> camera_gains{Vec3(1.0)};         // per camera (the last repeats for the rest)
  uint64_t seed = 11;

  int max_code() const { return (1 << bits) - 1; }
  Vec3 gains(int camera) const;
  // One exposure of a linear RGB image (interleaved floats) as codes (interleaved).
  std::vector<uint16_t> expose(const std::vector<float>& rgb, int camera, int exposure, uint64_t capture_key) const;

  static LdrSensor from_json(const nlohmann::json& j, const std::string& source);
  nlohmann::json to_json() const;
};

// The colour chart's 24 patch reflectances (linear RGB, Macbeth-like; docs/sensor.md), row
// by row from the top left as on the X-Rite ColorChecker Classic.
const std::vector<Vec3>& color_chart_reflectance_table();

}  // namespace cider
