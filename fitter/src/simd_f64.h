#pragma once
// Double-precision vectors one register wide (8 lanes with AVX-512, 4 with AVX2, 2 with SSE2)
// and the exp / log the double objective needs, from SLEEF's deterministic functions
// (Sleef_cinz_*: no FMA, the same algorithm on every vector extension, within 1 ulp). Compiled
// with -ffp-contract=off: every level computes the same doubles, so the double kernels are
// bit-identical across levels (objective_kernels.cpp).
#include <sleef.h>

#include <cstddef>
#include <cstdint>
#include <cstring>

namespace cider::fit::simd64 {

#if defined(__AVX512F__)
constexpr size_t kLanes = 8;
#elif defined(__AVX2__)
constexpr size_t kLanes = 4;
#else
constexpr size_t kLanes = 2;
#endif
typedef double vd __attribute__((vector_size(8 * kLanes)));
typedef int64_t vl __attribute__((vector_size(8 * kLanes)));

[[gnu::always_inline]] inline vd load(const double* p) {
  vd v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
// The first `count` lanes from p, the others `fill` (a block's tail).
[[gnu::always_inline]] inline vd load(const double* p, size_t count, double fill) {
  vd v;
  for (size_t i = 0; i < kLanes; ++i) v[i] = i < count ? p[i] : fill;
  return v;
}
[[gnu::always_inline]] inline void store(double* p, vd v) { std::memcpy(p, &v, sizeof v); }
[[gnu::always_inline]] inline void store(double* p, vd v, size_t count) {
  for (size_t i = 0; i < count; ++i) p[i] = v[i];
}
[[gnu::always_inline]] inline vd splat(double x) { return vd{} + x; }
[[gnu::always_inline]] inline vd select(vl mask, vd a, vd b) { return (vd)((mask & (vl)a) | (~mask & (vl)b)); }
[[gnu::always_inline]] inline vd vmin(vd a, vd b) { return select(a < b, a, b); }

// SLEEF's deterministic function f of this level's width: Sleef_cinz_<f>d<lanes>_u10<ext>.
#if defined(__AVX512F__)
#define CIDER_SLEEF(f, x) (vd) Sleef_cinz_##f##d8_u10avx512fnofma((__m512d)(x))
#elif defined(__AVX2__)
#define CIDER_SLEEF(f, x) (vd) Sleef_cinz_##f##d4_u10avx((__m256d)(x))
#else
#define CIDER_SLEEF(f, x) (vd) Sleef_cinz_##f##d2_u10sse2((__m128d)(x))
#endif
[[gnu::always_inline]] inline vd exp(vd x) { return CIDER_SLEEF(exp, x); }
[[gnu::always_inline]] inline vd log(vd x) { return CIDER_SLEEF(log, x); }
#undef CIDER_SLEEF

}  // namespace cider::fit::simd64
