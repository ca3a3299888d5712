#pragma once
// The single-precision log2 and exp2 of the float objective, over arrays (for tests and the
// bench's roofline; the objective inlines them). Error bounds (tested, FastMath.* in
// tests/test_fit_model.cpp):
//   fast_log2: positive normal floats, |error| <= kLog2AbsError * max(1, |log2 x|)
//   fast_exp2: y in [-126, 126], relative error <= kExp2RelError
#include <cstddef>

namespace cider::fit {

constexpr double kLog2AbsError = 0x1p-23;
constexpr double kExp2RelError = 2e-7;

void fast_log2(size_t n, const float* x, float* out);
void fast_exp2(size_t n, const float* y, float* out);

}  // namespace cider::fit
