// Measures the core's double-precision FMA throughput (the "peak" the objective's FLOP rate
// is compared with): 16 independent chains of 512-bit (or the widest available) FMAs, in
// double and in float.
#include <chrono>
#include <cstdint>

#include "cider/files.h"

// Compiled once per instruction-set level (cider/isa.h), so the peak is the dispatched level's.
namespace cider::fit::CIDER_ISA_NAMESPACE {

namespace {
template <class T>
double peak_gflops(double seconds) {
#if defined(__AVX512F__)
  constexpr int W = 64 / sizeof(T);
#elif defined(__AVX2__)
  constexpr int W = 32 / sizeof(T);
#else
  constexpr int W = 16 / sizeof(T);
#endif
  typedef T vec __attribute__((vector_size(W * sizeof(T))));
  constexpr int kChains = 16;
  vec acc[kChains], mul, add;
  for (int i = 0; i < W; ++i) {
    mul[i] = 0.999999;
    add[i] = 1e-7;
  }
  for (int c = 0; c < kChains; ++c)
    for (int i = 0; i < W; ++i) acc[c][i] = 1.0 + c + i;
  uint64_t iters = 0;
  auto t0 = std::chrono::steady_clock::now();
  double elapsed = 0;
  while (elapsed < seconds) {
    for (int r = 0; r < 100000; ++r)
      for (int c = 0; c < kChains; ++c) acc[c] = acc[c] * mul + add;  // contracted to FMA
    iters += 100000;
    elapsed = seconds_since(t0);
  }
  volatile double sink = 0;
  for (int c = 0; c < kChains; ++c)
    for (int i = 0; i < W; ++i) sink = sink + acc[c][i];
  return double(iters) * kChains * W * 2 / elapsed * 1e-9;
}
}  // namespace

double measure_peak_gflops(double seconds) { return peak_gflops<double>(seconds); }
double measure_peak_gflops_f32(double seconds) { return peak_gflops<float>(seconds); }

}  // namespace cider::fit::CIDER_ISA_NAMESPACE
