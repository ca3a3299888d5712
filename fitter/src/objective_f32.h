#pragma once
// The objective in single precision, one register of lanes (simd_f32.h: 16, 8 or 4): what differential evolution's
// selection evaluates. The same model and clamps as the double kernels (objective_kernels.h);
// powers as exp2(n log2 base) with n log2 base capped at log_cap / ln 2 and floored at -126
// (2^-126 ~ 1e-38 stands for 0). Sums are taken per lane in float (<= 64 / 128 / 256 terms per
// lane for 1024 samples at 16 / 8 / 4 lanes) and across lanes in double.
//
// Error against the double objective (tested in FitModel.SinglePrecisionObjectiveMatchesDouble):
// the lobe's relative error is about n ln2 times the log2's error, which is dominated by the
// base's rounding to float (~3 2^-24 relative): ~6e-5 for n = 300, ~2e-3 at the bound n = 1e4;
// near the optimum E is within 1e-4 relative (measured 3.5e-5). DE's selection tolerates that;
// reported objectives and LM (polish) stay in double.
#include <cstddef>
#include <memory>

#include "cider/fit/texel.h"
#include "objective_kernels.h"

namespace cider::fit::kernels {

// One texel's samples in float, padded to a multiple of 16 lanes (every level's simd::kLanes
// divides it; padding: mask 0, so it adds nothing to any sum), 64-byte aligned.
constexpr size_t kPadLanes = 16;
class SamplesF32 {
 public:
  SamplesF32() = default;
  explicit SamplesF32(const TexelData& t);
  size_t size() const { return n_; }
  size_t padded() const { return padded_; }
  // Arrays of padded() floats.
  enum Array { Px, Py, Pz, Wix, Wiy, Wiz, Wox, Woy, Woz, InvWiz, R, G, B, Mask, Spec, Weight, kArrays };
  const float* operator[](Array a) const { return data_.get() + size_t(a) * padded_; }
  float* scratch(Array a) const { return data_.get() + size_t(a) * padded_; }

 private:
  struct Free {
    void operator()(float* p) const;
  };
  size_t n_ = 0, padded_ = 0;
  std::unique_ptr<float[], Free> data_;
};

// E = sum_j sum_c (I_c - w_j (rho_c/pi + spec_j))^2 over the texel's samples, w_j the irradiance
// ratio with a normal offset (`frame`, 9 numbers as lobe_sum_rotated; null: the given normal,
// w = 1), times the sample weight s_j where the texel has weights (I_c then holds s_j I_c). With `project`, rho_over_pi is solved in closed form (diffuse_projection, clamped to
// [0, 1/pi]) and written back; else it is read.
double objective_f32(const SamplesF32& s, const Lobes& l, const double* frame, double log_cap, bool project,
                     double rho_over_pi[3]);

// The lanes of the float kernels at the dispatched level (for the bench's labels).
size_t float_lanes();

}  // namespace cider::fit::kernels
