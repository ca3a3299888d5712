#pragma once
// One texel's observations, structure of arrays: the fitter's unit of work.
// Directions are unit vectors in the texel's tangent frame (x = tangent, y = bitangent,
// z = normal), both pointing away from the surface; reflectance is the observed BRDF value
// per RGB channel (radiance divided by the lamp's irradiance I cos(theta_i) / d^2).
#include <cstdint>
#include <string>
#include <vector>

namespace cider::fit {

struct TexelData {
  uint64_t id = 0;
  std::vector<double> wix, wiy, wiz, wox, woy, woz;  // directions
  std::vector<double> r, g, b;                        // observed reflectance, 1/sr
  // Per sample: the standard uncertainty of its reflectance (1/sr, every channel) as the
  // resampler estimated it (samples format 3); empty when the samples carry none.
  std::vector<double> sigma;
  // Per sample: the objective's factor on its residual, the square root of its least-squares
  // weight (sample_weights.h); empty = 1 for every sample.
  std::vector<double> weight;
  // The largest jump (degrees) of the mesh's shading normal across an edge near the texel
  // (the samples header's `normal_jump_deg`; 0: none, or not recorded). Where it exceeds
  // kCreaseDeg model selection does not offer the normal (surface.h).
  double normal_jump_deg = 0;
  size_t size() const { return wix.size(); }
  void reserve(size_t n);
  void add(const double wi[3], const double wo[3], const double rgb[3]);

  // Mean observed reflectance per channel: the CIDER case descriptor (paper 4.2: similarity
  // is Euclidean distance in RGB space).
  void mean_rgb(double out[3]) const;

  // Throws cider::Error(source, ...) naming the texel and sample on NaN/Inf, a direction
  // that is not a unit vector, a negative or non-finite sigma or weight, or a sigma / weight
  // array of another length. (Negative reflectance is legal: sensor noise makes it.)
  void validate(const std::string& source) const;
};

}  // namespace cider::fit
