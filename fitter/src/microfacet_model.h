#pragma once
// The microfacet family's objective (cider/microfacet.h). Its row of the family table
// (family_model.h: F0 r, g, b and ln alpha in the one lobe's slot) is microfacet_model.cpp.
#include <array>
#include <vector>

#include "cider/fit/model.h"

namespace cider::fit {

// Rows t', b', n' of the frame of the normal n' = normalize(a, b, 1) in the texel's tangent
// frame (model.cpp).
void rotated_frame(double a, double b, double f[9]);
// v in that frame (f: its rows).
inline Vec3 in_frame(const double f[9], const Vec3& v) {
  return {f[0] * v.x + f[1] * v.y + f[2] * v.z, f[3] * v.x + f[4] * v.y + f[5] * v.z, f[6] * v.x + f[7] * v.y + f[8] * v.z};
}

// E(x) and the residuals for the microfacet family, in double precision (no single-precision
// kernel: DE selects by this too). The model of sample j is w_j (rho_d / pi + s_c(j)) with
// s_c = g (x^5 + F0_c (1 - x^5)), g = D G / (4 cos_i cos_o) and x = 1 - wo'.wm in the fitted
// frame, and w_j the irradiance ratio (1 without a normal offset): Microfacet::eval, split so
// that rho_d and F0 enter linearly.
class MicrofacetObjective {
 public:
  // With sample weights (TexelData::weight) every residual is scaled by the sample's weight.
  MicrofacetObjective(const TexelData& t, const ModelSpec& m);
  double value(const double* x, double* rho_out) const;
  // Analytic columns for rho_d and F0, central differences (step 1e-6) for ln alpha and the
  // normal offset.
  void residuals(const double* x, double* r, double* jac) const;

 private:
  // g, g x^5 and w per sample at p into g_, gx5_, w_; the closed-form rho_d / pi given them
  // and F0, in [0, 1 / pi].
  void terms(const Params& p) const;
  void project_rho(const Vec3& f0, double rho_pi[3]) const;
  // Residuals at x (rho_d projected if the spec says so); rho_pi receives the rho_d / pi used.
  void residuals_at(const double* x, double* r, double rho_pi[3]) const;

  const TexelData& t_;
  ModelSpec spec_;
  mutable std::vector<double> g_, gx5_, w_, r_;  // r_: value()'s residuals, kept across calls
  std::array<const double*, 3> I_{};  // the observations, weighted (weighted_I_) or t_'s
  std::vector<double> weighted_I_;
};

}  // namespace cider::fit
