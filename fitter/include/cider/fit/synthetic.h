#pragma once
// Synthetic texel problems with known parameters and rig-like direction sets, for tests
// and benchmarks: the directions a texel of the default rig (scenes/rig_default.json: 4
// turntable angles, 6 cameras on an arc of 0.5 m, 4 arm angles x 11 lamps on an arc of
// 0.6 m) would see, with both directions above a grazing threshold.
#include <array>
#include <cstdint>
#include <vector>

#include "cider/fit/model.h"

namespace cider::fit {

// (wi, wo) pairs in the tangent frame of a texel at `position` (m, world) with unit
// `normal` and `tangent`; only pairs with wi.z, wo.z >= min_cos.
std::vector<std::array<double, 6>> rig_like_directions(const std::array<double, 3>& position,
                                                       const std::array<double, 3>& normal,
                                                       const std::array<double, 3>& tangent, double min_cos = 0.1);

// Observations f_r(truth) at the directions, plus Gaussian noise of standard deviation
// noise_sigma * f (relative) if noise_sigma > 0.
TexelData synthesize(const Params& truth, const std::vector<std::array<double, 6>>& dirs, double noise_sigma = 0,
                     uint64_t seed = 1, uint64_t id = 0);

// A glazed-ceramic-like ground truth: two Phong-like lobes (broad + sharp) and a diffuse
// colour, blended between two glazes by w in [0, 1] (as the bundled figurine).
Params ceramic_truth(double w);

struct SyntheticSurface {
  std::vector<TexelData> texels;
  std::vector<Params> truth;
};
// An nx x ny grid of texels on a spatially coherent surface: parameters blend smoothly
// between two glazes (ceramic_truth) across the grid, normals sweep a cap of directions.
SyntheticSurface synthetic_surface(int nx, int ny, int lobes = 2, double noise_sigma = 0, uint64_t seed = 1);

}  // namespace cider::fit
