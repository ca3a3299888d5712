#include "cider/sensor.h"

#include <cmath>
#include <nlohmann/json.hpp>
#include <random>

#include "cider/error.h"
#include "cider/rng.h"

namespace cider {

void SensorNoise::apply(std::vector<float>& rgb, uint64_t capture_index) const {
  if (!enabled) return;
  for (size_t i = 0; i < rgb.size(); ++i) {
    Rng rng(hash_ids({seed, capture_index, i}));
    double electrons_mean = std::max(0.0, double(rgb[i])) * gain_e_per_unit;
    double e = 0;
    if (electrons_mean > 0) {
      std::poisson_distribution<long long> poisson(electrons_mean);
      e = static_cast<double>(poisson(rng));
    }
    if (read_noise_e > 0) {
      std::normal_distribution<double> gauss(0.0, read_noise_e);
      e += gauss(rng);
    }
    if (full_well_e > 0) e = std::min(e, full_well_e);
    rgb[i] = static_cast<float>(std::max(0.0, e) / gain_e_per_unit);
  }
}

SensorNoise SensorNoise::from_json(const nlohmann::json& j, const std::string& source) {
  SensorNoise s;
  if (!j.is_object()) throw Error(source, "\"sensor\" must be an object");
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string& k = it.key();
    if (k == "enabled") s.enabled = it->get<bool>();
    else if (k == "gain_e_per_unit") s.gain_e_per_unit = it->get<double>();
    else if (k == "read_noise_e") s.read_noise_e = it->get<double>();
    else if (k == "full_well_e") s.full_well_e = it->get<double>();
    else if (k == "seed") s.seed = it->get<uint64_t>();
    else if (k == "model") continue;  // informational text written by to_json
    else throw Error(source, "sensor: unknown field \"" + k + "\"");
  }
  if (!(s.gain_e_per_unit > 0)) throw Error(source, "sensor.gain_e_per_unit must be > 0");
  if (!(s.read_noise_e >= 0)) throw Error(source, "sensor.read_noise_e must be >= 0");
  if (!(s.full_well_e >= 0)) throw Error(source, "sensor.full_well_e must be >= 0");
  return s;
}

nlohmann::json SensorNoise::to_json() const {
  return {{"enabled", enabled}, {"gain_e_per_unit", gain_e_per_unit}, {"read_noise_e", read_noise_e},
          {"full_well_e", full_well_e}, {"seed", seed},
          {"model", "(Poisson(g L) + Normal(0, read_noise_e)) / g, clipped to [0, full_well_e / g]"}};
}

}  // namespace cider
