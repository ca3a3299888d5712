#pragma once
// Optional Poisson-Gaussian sensor noise (a study axis). A linear radiance value L becomes
//   (Poisson(g L) + Normal(0, sigma_read)) / g, clipped to [0, full_well / g] when a full
// well is set, where g is the gain in electrons per unit radiance. Each capture has its own
// noise stream derived from (noise seed, capture index, pixel), independent of the render
// seed, so the same clean render can be re-noised for a sweep.
#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

namespace cider {

struct SensorNoise {
  bool enabled = false;
  double gain_e_per_unit = 1000.0;  // electrons per unit of radiance (W m^-2 sr^-1)
  double read_noise_e = 2.0;        // standard deviation of the read noise, electrons
  double full_well_e = 0.0;         // saturation in electrons; 0 = none
  uint64_t seed = 7;

  // Applies the noise in place to interleaved RGB floats.
  void apply(std::vector<float>& rgb, uint64_t capture_index) const;
  static SensorNoise from_json(const nlohmann::json& j, const std::string& source);
  nlohmann::json to_json() const;
};

}  // namespace cider
