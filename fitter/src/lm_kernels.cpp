#include "lm_kernels.h"

#include <Eigen/Core>

// Compiled once per instruction-set level (cider/isa.h); kernel_dispatch.cpp calls the CPU's.
namespace cider::opt::CIDER_ISA_NAMESPACE {

void column_normal_equations(size_t m, size_t d, const double* J, const double* r, double* H, double* g) {
  using Column = Eigen::Map<const Eigen::VectorXd>;
  const Column res(r, Eigen::Index(m));
  for (size_t a = 0; a < d; ++a) {
    const Column ca(J + a * m, Eigen::Index(m));
    g[a] = ca.dot(res);
    for (size_t b = 0; b <= a; ++b) H[a + b * d] = H[b + a * d] = ca.dot(Column(J + b * m, Eigen::Index(m)));
  }
}

}  // namespace cider::opt::CIDER_ISA_NAMESPACE
