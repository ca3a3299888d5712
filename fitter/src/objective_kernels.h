#pragma once
// Vectorised objective kernels: explicit vectors of the level's width, SLEEF's deterministic
// exp / log (within 1 ulp), no contraction and sums in a fixed order, so every kernel level
// computes the same doubles (objective_kernels.cpp, simd_f64.h).
// Arithmetic only on validated data: no NaN tests in here.
#include <cstddef>

namespace cider::fit::kernels {

struct Lobes {
  int count = 0;
  double cx[3], cy[3], cz[3], n[3];
};

// spec[j] = sum_k max(0, base_kj)^n_k with base_kj = cx px[j] + cy py[j] + cz pz[j],
// n ln base capped at log_cap.
void lobe_sum(size_t n, const double* px, const double* py, const double* pz, const Lobes& l, double log_cap,
              double* spec);

// The same with the normal replaced: directions are re-expressed in the frame (t, b, nrm)
// (9 numbers, rows). weight[j] is the model's factor on the whole BRDF: 0 when a direction
// is below the new horizon (and then spec[j] = 0), else the irradiance ratio
// (wi . nrm) / wi.z, since the samples' reflectance was divided by the irradiance at the
// given normal (wi.z > 0 in every sample).
void lobe_sum_rotated(size_t n, const double* wix, const double* wiy, const double* wiz, const double* wox,
                      const double* woy, const double* woz, const double* frame, const Lobes& l, double log_cap,
                      double* spec, double* weight);

// The lobe sum with its derivatives, for the Jacobian. d holds 4K arrays of n (lobe k: d spec /
// d Cx_k, Cy_k, Cz_k, ln n_k at offsets (4k + q) n); zero where a base is <= 0 or the cap
// is active, as the clamped model's derivative.
void lobe_sum_jacobian(size_t n, const double* px, const double* py, const double* pz, const Lobes& l,
                       double log_cap, double* spec, double* d);

// The rotated lobe sum with its derivatives: besides spec and weight as lobe_sum_rotated,
// d holds 4K + 4 arrays of n: the 4K lobe columns of spec, then d spec / da, d spec / db,
// d weight / da, d weight / db (frame_a, frame_b: the frame's derivatives by the normal
// offset a and b). Every derivative is 0 below the new horizon.
void lobe_sum_rotated_jacobian(size_t n, const double* wix, const double* wiy, const double* wiz,
                               const double* wox, const double* woy, const double* woz, const double* frame,
                               const double* frame_a, const double* frame_b, const Lobes& l, double log_cap,
                               double* spec, double* weight, double* d);

// Sum over samples of (I_c - w (rho_c/pi + spec))^2 over the three channels, w = valid[j];
// `valid` may be null (all 1). rho_over_pi: 3 numbers.
double squared_error(size_t n, const double* r, const double* g, const double* b, const double* spec,
                     const double* valid, const double* rho_over_pi);

// Variable projection: per channel the least-squares rho_c/pi given the lobes and weights
// (sum w (I_c - w spec) / sum w^2; the mean of I_c - spec when every w is 1). Returns the
// number of samples with w > 0.
double diffuse_projection(size_t n, const double* r, const double* g, const double* b, const double* spec,
                          const double* valid, double* rho_over_pi);

// exp and log over arrays through the same SLEEF calls as the kernels (the bench's roofline).
void exp_array(size_t n, const double* x, double* out);
void log_array(size_t n, const double* x, double* out);

}  // namespace cider::fit::kernels
