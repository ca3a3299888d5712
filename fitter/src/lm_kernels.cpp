#include "lm_kernels.h"

// Compiled once per instruction-set level (cider/isa.h); kernel_dispatch.cpp calls the CPU's.
// Without contraction (CMakeLists.txt), with a fixed 8-way split of every dot product: each
// level computes the same sums in the same order, so H and g are bit-identical across levels.
namespace cider::opt::CIDER_ISA_NAMESPACE {
namespace {
double dot(const double* __restrict a, const double* __restrict b, size_t m) {
  double acc[8] = {};
  size_t i = 0;
  for (; i + 8 <= m; i += 8)
    for (int l = 0; l < 8; ++l) acc[l] += a[i + l] * b[i + l];
  for (int l = 0; i < m; ++i, ++l) acc[l] += a[i] * b[i];
  return ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
}
}  // namespace

void column_normal_equations(size_t m, size_t d, const double* J, const double* r, double* H, double* g) {
  for (size_t a = 0; a < d; ++a) {
    const double* ca = J + a * m;
    g[a] = dot(ca, r, m);
    for (size_t b = 0; b <= a; ++b) H[a + b * d] = H[b + a * d] = dot(ca, J + b * m, m);
  }
}

}  // namespace cider::opt::CIDER_ISA_NAMESPACE
