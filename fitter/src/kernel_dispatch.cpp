// The fitter's kernel entry points: each calls the kernels of kernel_isa()'s level
// (objective_kernels.cpp, objective_f32.cpp, fast_math.cpp, peak_flops.cpp and lm_kernels.cpp
// are compiled once per level into the namespaces isa_<level>, cider/isa.h).
#include "cider/fit/fast_math.h"
#include "cider/isa.h"
#include "lm_kernels.h"
#include "objective_f32.h"
#include "objective_kernels.h"
#include "peak_flops.h"

namespace cider::opt {

#define CIDER_DECLARE_LM_KERNELS(ns) \
  namespace ns {                     \
  decltype(opt::column_normal_equations) column_normal_equations; \
  }
CIDER_FOR_EACH_ISA_NAMESPACE(CIDER_DECLARE_LM_KERNELS)

void column_normal_equations(size_t m, size_t d, const double* J, const double* r, double* H, double* g) {
  CIDER_ISA_DISPATCH(column_normal_equations, m, d, J, r, H, g);
}

}  // namespace cider::opt

namespace cider::fit {

#define CIDER_DECLARE_FIT_KERNELS(ns)                                        \
  namespace ns {                                                             \
  decltype(fit::fast_log2) fast_log2;                                        \
  decltype(fit::fast_exp2) fast_exp2;                                        \
  decltype(fit::measure_peak_gflops) measure_peak_gflops;                    \
  decltype(fit::measure_peak_gflops_f32) measure_peak_gflops_f32;            \
  }                                                                          \
  namespace kernels::ns {                                                    \
  decltype(kernels::lobe_sum) lobe_sum;                                      \
  decltype(kernels::lobe_sum_rotated) lobe_sum_rotated;                      \
  decltype(kernels::lobe_sum_jacobian) lobe_sum_jacobian;                    \
  decltype(kernels::lobe_sum_rotated_jacobian) lobe_sum_rotated_jacobian;    \
  decltype(kernels::squared_error) squared_error;                            \
  decltype(kernels::diffuse_projection) diffuse_projection;                  \
  decltype(kernels::exp_array) exp_array;                                    \
  decltype(kernels::log_array) log_array;                                    \
  decltype(kernels::objective_f32) objective_f32;                            \
  decltype(kernels::float_lanes) float_lanes;                                \
  }
CIDER_FOR_EACH_ISA_NAMESPACE(CIDER_DECLARE_FIT_KERNELS)

void fast_log2(size_t n, const float* x, float* out) { CIDER_ISA_DISPATCH(fast_log2, n, x, out); }
void fast_exp2(size_t n, const float* y, float* out) { CIDER_ISA_DISPATCH(fast_exp2, n, y, out); }
double measure_peak_gflops(double seconds) { CIDER_ISA_DISPATCH(measure_peak_gflops, seconds); }
double measure_peak_gflops_f32(double seconds) { CIDER_ISA_DISPATCH(measure_peak_gflops_f32, seconds); }

namespace kernels {

void lobe_sum(size_t n, const double* px, const double* py, const double* pz, const Lobes& l, double log_cap,
              double* spec) {
  CIDER_ISA_DISPATCH(lobe_sum, n, px, py, pz, l, log_cap, spec);
}
void lobe_sum_rotated(size_t n, const double* wix, const double* wiy, const double* wiz, const double* wox,
                      const double* woy, const double* woz, const double* frame, const Lobes& l, double log_cap,
                      double* spec, double* weight) {
  CIDER_ISA_DISPATCH(lobe_sum_rotated, n, wix, wiy, wiz, wox, woy, woz, frame, l, log_cap, spec, weight);
}
void lobe_sum_jacobian(size_t n, const double* px, const double* py, const double* pz, const Lobes& l,
                       double log_cap, double* spec, double* d) {
  CIDER_ISA_DISPATCH(lobe_sum_jacobian, n, px, py, pz, l, log_cap, spec, d);
}
void lobe_sum_rotated_jacobian(size_t n, const double* wix, const double* wiy, const double* wiz,
                               const double* wox, const double* woy, const double* woz, const double* frame,
                               const double* frame_a, const double* frame_b, const Lobes& l, double log_cap,
                               double* spec, double* weight, double* d) {
  CIDER_ISA_DISPATCH(lobe_sum_rotated_jacobian, n, wix, wiy, wiz, wox, woy, woz, frame, frame_a, frame_b, l, log_cap,
                     spec, weight, d);
}
double squared_error(size_t n, const double* r, const double* g, const double* b, const double* spec,
                     const double* valid, const double* rho_over_pi) {
  CIDER_ISA_DISPATCH(squared_error, n, r, g, b, spec, valid, rho_over_pi);
}
double diffuse_projection(size_t n, const double* r, const double* g, const double* b, const double* spec,
                          const double* valid, double* rho_over_pi) {
  CIDER_ISA_DISPATCH(diffuse_projection, n, r, g, b, spec, valid, rho_over_pi);
}
void exp_array(size_t n, const double* x, double* out) { CIDER_ISA_DISPATCH(exp_array, n, x, out); }
void log_array(size_t n, const double* x, double* out) { CIDER_ISA_DISPATCH(log_array, n, x, out); }
double objective_f32(const SamplesF32& s, const Lobes& l, const double* frame, double log_cap, bool project,
                     double rho_over_pi[3]) {
  CIDER_ISA_DISPATCH(objective_f32, s, l, frame, log_cap, project, rho_over_pi);
}

size_t float_lanes() { CIDER_ISA_DISPATCH(float_lanes); }

}  // namespace kernels
}  // namespace cider::fit
