#pragma once
// What every reflectance family's importance sampling returns.
#include "cider/frame.h"

namespace cider {

struct BrdfSample {
  Vec3 wi;       // sampled incident direction (local frame, wi.z > 0)
  Vec3 f;        // BRDF value f_r(wi, wo) per channel
  double pdf;    // solid-angle density of the sampling strategy at wi (> 0)
};

}  // namespace cider
