#pragma once
// The normal equations of LM's iteration as a kernel: compiled once per instruction-set level
// (lm_kernels.cpp, cider/isa.h), called through kernel_dispatch.cpp.
#include <cstddef>

namespace cider::opt {

// H = J^T J (both triangles, column-major d x d) and g = J^T r for a column-major J (m x d).
void column_normal_equations(size_t m, size_t d, const double* J, const double* r, double* H, double* g);

}  // namespace cider::opt
