#include "cider/ldr.h"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <random>
#include <set>

#include "cider/error.h"
#include "cider/rng.h"

namespace cider {
using nlohmann::json;


double ResponseCurve::operator()(double x) const {
  x = std::clamp(x, 0.0, 1.0);
  return std::pow((1 + knee) * x / (x + knee), 1.0 / gamma);
}

double ResponseCurve::inverse(double y) const {
  y = std::clamp(y, 0.0, 1.0);
  const double u = std::pow(y, gamma);  // = (1 + k) x / (x + k)
  return u * knee / (1 + knee - u);
}

Vec3 LdrSensor::gains(int camera) const {
  if (camera_gains.empty()) return Vec3(1.0);
  return camera_gains[size_t(std::min<int>(camera, int(camera_gains.size()) - 1))];
}

std::vector<uint16_t> LdrSensor::expose(const std::vector<float>& rgb, int camera, int exposure,
                                        uint64_t capture_key) const {
  const Vec3 g = gains(camera);
  const double t = exposures.at(size_t(exposure));
  const double scale = t / white_radiance;
  std::vector<uint16_t> codes(rgb.size());
  for (size_t i = 0; i < rgb.size(); ++i) {
    const double x = std::max(0.0, double(rgb[i])) * g[int(i % 3)] * scale;
    Rng rng(hash_ids({seed, capture_key, uint64_t(exposure), i}));
    double e = x * full_well_e;
    if (e < 1000) {
      // Exact Poisson where it differs from its normal approximation; the read noise added.
      if (e > 0) {
        std::poisson_distribution<long long> poisson(e);
        e = double(poisson(rng));
      }
      e += read_noise_e * rng.normal();
    } else {
      // Poisson(e) + Normal(0, s^2) ~ Normal(e, e + s^2) within 1/sqrt(e) < 3% of a standard
      // deviation in skewness: one Box-Muller draw instead of a rejection sampler.
      e += std::sqrt(e + read_noise_e * read_noise_e) * rng.normal();
    }
    const double y = response(std::clamp(e / full_well_e, 0.0, 1.0));
    codes[i] = uint16_t(std::lround(y * max_code()));
  }
  return codes;
}

LdrSensor LdrSensor::from_json(const json& j, const std::string& source) {
  const std::string where = source + " field \"ldr\"";  // the rig's (and the manifest's) top-level key
  if (!j.is_object()) throw Error(where, "must be an object");
  static const std::set<std::string> keys = {"enabled", "bits", "exposures", "white_radiance", "full_well_e",
                                             "read_noise_e", "response", "camera_gains", "seed", "model", "note"};
  for (auto it = j.begin(); it != j.end(); ++it)
    if (!keys.count(it.key())) throw Error(where, "unknown field \"" + it.key() + "\"");
  LdrSensor s;
  try {
    s.enabled = j.value("enabled", s.enabled);
    s.bits = j.value("bits", s.bits);
    if (j.contains("exposures")) s.exposures = j["exposures"].get<std::vector<double>>();
    s.white_radiance = j.value("white_radiance", s.white_radiance);
    s.full_well_e = j.value("full_well_e", s.full_well_e);
    s.read_noise_e = j.value("read_noise_e", s.read_noise_e);
    s.seed = j.value("seed", s.seed);
    if (j.contains("response")) {
      s.response.gamma = j["response"].value("gamma", s.response.gamma);
      s.response.knee = j["response"].value("knee", s.response.knee);
    }
    if (j.contains("camera_gains")) {
      s.camera_gains.clear();
      for (const json& g : j["camera_gains"]) {
        auto v = g.get<std::vector<double>>();
        if (v.size() != 3) throw Error(where, "camera_gains entries must be [r, g, b]");
        s.camera_gains.push_back({v[0], v[1], v[2]});
      }
    }
  } catch (const json::exception& e) {
    throw Error(where, std::string("wrong type: ") + e.what());
  }
  if (s.bits != 8 && s.bits != 12) throw Error(where, "bits must be 8 or 12");
  if (s.exposures.size() < 2) throw Error(where, "a bracket needs at least 2 exposures");
  for (size_t k = 0; k < s.exposures.size(); ++k)
    if (!(s.exposures[k] > 0) || (k > 0 && !(s.exposures[k] > s.exposures[k - 1])))
      throw Error(where, "exposures must be positive and increasing");
  if (!(s.white_radiance > 0) || !(s.full_well_e > 0) || !(s.read_noise_e >= 0))
    throw Error(where, "white_radiance and full_well_e must be > 0, read_noise_e >= 0");
  if (!(s.response.gamma > 0) || !(s.response.knee > 0)) throw Error(where, "response gamma and knee must be > 0");
  for (const Vec3& g : s.camera_gains)
    if (!(g.x > 0 && g.y > 0 && g.z > 0)) throw Error(where, "camera gains must be > 0");
  return s;
}

json LdrSensor::to_json() const {
  json gains = json::array();
  for (const Vec3& g : camera_gains) gains.push_back({g.x, g.y, g.z});
  return {{"enabled", enabled},
          {"bits", bits},
          {"exposures", exposures},
          {"white_radiance", white_radiance},
          {"full_well_e", full_well_e},
          {"read_noise_e", read_noise_e},
          {"response", {{"gamma", response.gamma}, {"knee", response.knee}}},
          {"camera_gains", gains},
          {"seed", seed},
          {"model", "x = g_c t L / white_radiance; e = Poisson(x full_well) + N(0, read_noise); code = round(f(clamp(e / "
                    "full_well, 0, 1)) (2^bits - 1)); f(x) = ((1 + knee) x / (x + knee))^(1 / gamma)"}};
}

const std::vector<Vec3>& color_chart_reflectance_table() {
  // sRGB (D65) values of the ColorChecker Classic as commonly published (e.g. BabelColor's
  // averages), linearised with the sRGB transfer function: an RGB stand-in for the chart,
  // not its spectra.
  static const std::vector<Vec3> rho = [] {
    const int srgb[24][3] = {{115, 82, 68},   {194, 150, 130}, {98, 122, 157},  {87, 108, 67},   {133, 128, 177},
                             {103, 189, 170}, {214, 126, 44},  {80, 91, 166},   {193, 90, 99},   {94, 60, 108},
                             {157, 188, 64},  {224, 163, 46},  {56, 61, 150},   {70, 148, 73},   {175, 54, 60},
                             {231, 199, 31},  {187, 86, 149},  {8, 133, 161},   {243, 243, 242}, {200, 200, 200},
                             {160, 160, 160}, {122, 122, 121}, {85, 85, 85},    {52, 52, 52}};
    std::vector<Vec3> out;
    for (const auto& p : srgb) {
      Vec3 v;
      for (int c = 0; c < 3; ++c) {
        const double s = p[c] / 255.0;
        v[c] = s <= 0.04045 ? s / 12.92 : std::pow((s + 0.055) / 1.055, 2.4);
      }
      out.push_back(v);
    }
    return out;
  }();
  return rho;
}

}  // namespace cider
