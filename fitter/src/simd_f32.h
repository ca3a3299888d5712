#pragma once
// Single-precision vectors one register wide (GCC vector extensions: 16 lanes with AVX-512, 8
// with AVX2, 4 with SSE2) and the log2 / exp2 the float objective needs. Wider-than-register
// vectors would be split by GCC, but their comparisons scalarised (4-5x slower on AVX2).
// Compile with -ffp-contract=off: the only fused operations are the explicit fma() calls, the
// same on every level (an instruction, or std::fmaf on the baseline), so every level computes
// the same floats. Without -ffast-math (the rounding trick in exp2 needs IEEE order).
//
// Accuracy (tested in test_fit_model.cpp, FastMath.*): log2 on positive normal floats, absolute
// error <= 2^-23 * max(1, |log2 x|); exp2 on [-126, 126], relative error <= 2e-7.
// Polynomials: least-squares fits on Chebyshev nodes with Lawson reweighting (near minimax),
// log2(1 + t) = t P8(t) for t in [sqrt(1/2) - 1, sqrt(2) - 1], 2^f = Q6(f) for f in [-1/2, 1/2].
#include <cstddef>
#include <cstdint>
#include <cmath>
#include <cstring>
#include <immintrin.h>

namespace cider::fit::simd {

#if defined(__AVX512F__)
constexpr size_t kLanes = 16;
#elif defined(__AVX2__)
constexpr size_t kLanes = 8;
#else
constexpr size_t kLanes = 4;
#endif
typedef float vf __attribute__((vector_size(4 * kLanes)));
typedef int32_t vi __attribute__((vector_size(4 * kLanes)));

[[gnu::always_inline]] inline vf load(const float* p) {
  vf v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
[[gnu::always_inline]] inline void store(float* p, vf v) { std::memcpy(p, &v, sizeof v); }
[[gnu::always_inline]] inline vf splat(float x) { return vf{} + x; }
[[gnu::always_inline]] inline vf select(vi mask, vf a, vf b) { return (vf)((mask & (vi)a) | (~mask & (vi)b)); }
[[gnu::always_inline]] inline vf vmin(vf a, vf b) { return select(a < b, a, b); }
[[gnu::always_inline]] inline vf vmax(vf a, vf b) { return select(a > b, a, b); }
// a * b + c rounded once, on every level: the FMA instruction where the level has one, else
// the correctly rounded std::fmaf per lane (the x86-64 baseline: slow, but the same numbers).
[[gnu::always_inline]] inline vf fma(vf a, vf b, vf c) {
#if defined(__AVX512F__)
  return (vf)_mm512_fmadd_ps((__m512)a, (__m512)b, (__m512)c);
#elif defined(__FMA__)
  return (vf)_mm256_fmadd_ps((__m256)a, (__m256)b, (__m256)c);
#else
  vf r;
  for (size_t i = 0; i < kLanes; ++i) r[i] = std::fmaf(a[i], b[i], c[i]);
  return r;
#endif
}
[[gnu::always_inline]] inline vf fma(vf a, vf b, float c) { return fma(a, b, splat(c)); }

// log2 of positive normal floats (x <= 0, subnormals, inf and NaN: undefined).
[[gnu::always_inline]] inline vf log2(vf x) {
  vi bits = (vi)x;
  vi e = ((bits >> 23) & 0xff) - 127;
  vf m = (vf)((bits & 0x007fffff) | 0x3f800000);  // mantissa in [1, 2)
  vi big = m > 1.41421356f;                       // reduce to [sqrt(1/2), sqrt(2))
  m = select(big, m * 0.5f, m);
  e = e - big;  // big is -1 where true
  vf t = m - 1.0f;
  vf p = splat(0x1.01b364p-3f);
  p = fma(p, t, -0x1.a87b5ap-3f);
  p = fma(p, t, 0x1.b9c99ap-3f);
  p = fma(p, t, -0x1.e95c2cp-3f);
  p = fma(p, t, 0x1.26d382p-2f);
  p = fma(p, t, -0x1.715c4cp-2f);
  p = fma(p, t, 0x1.ec73d6p-2f);
  p = fma(p, t, -0x1.71547p-1f);
  p = fma(p, t, 0x1.715476p+0f);
  return fma(t, p, __builtin_convertvector(e, vf));
}

// 2^y for y in [-126, 126] (callers clamp).
[[gnu::always_inline]] inline vf exp2(vf y) {
  const float shifter = 0x1.8p23f;  // adding it rounds to an integer (|y| < 2^22)
  vf k = (y + shifter) - shifter;
  vf f = y - k;  // [-1/2, 1/2]
  vf p = splat(0x1.41d31cp-13f);
  p = fma(p, f, 0x1.5f456ap-10f);
  p = fma(p, f, 0x1.3b2dbcp-7f);
  p = fma(p, f, 0x1.c6aed4p-5f);
  p = fma(p, f, 0x1.ebfbdap-3f);
  p = fma(p, f, 0x1.62e43p-1f);
  p = fma(p, f, 1.0f);
  vi scale = (__builtin_convertvector(k, vi) + 127) << 23;
  return p * (vf)scale;
}

}  // namespace cider::fit::simd
