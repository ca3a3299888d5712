#include "cider/fit/fast_math.h"

#include "simd_f32.h"

// Compiled once per instruction-set level (cider/isa.h); kernel_dispatch.cpp calls the CPU's.
namespace cider::fit::CIDER_ISA_NAMESPACE {

namespace {
template <class F>
void map(size_t n, const float* in, float* out, F f) {
  size_t j = 0;
  for (; j + simd::kLanes <= n; j += simd::kLanes) simd::store(out + j, f(simd::load(in + j)));
  if (j < n) {  // the tail through a padded block
    float a[simd::kLanes] = {}, b[simd::kLanes];
    for (size_t i = j; i < n; ++i) a[i - j] = in[i];
    for (size_t i = n - j; i < simd::kLanes; ++i) a[i] = 1.0f;
    simd::store(b, f(simd::load(a)));
    for (size_t i = j; i < n; ++i) out[i] = b[i - j];
  }
}
}  // namespace

void fast_log2(size_t n, const float* x, float* out) { map(n, x, out, [](simd::vf v) { return simd::log2(v); }); }
void fast_exp2(size_t n, const float* y, float* out) { map(n, y, out, [](simd::vf v) { return simd::exp2(v); }); }

}  // namespace cider::fit::CIDER_ISA_NAMESPACE
