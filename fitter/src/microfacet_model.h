#pragma once
// The fitter's view of the microfacet family (cider/microfacet.h): what fills the specular
// slot of the search vector (F0 r, g, b, ln alpha), its box, initial guess and texels.csv
// columns, and its objective. rho_d and the normal offset are laid out as for every family
// (model.h).
#include <string>
#include <vector>

#include "cider/fit/model.h"

namespace cider::fit {

// Rows t', b', n' of the frame of the normal n' = normalize(a, b, 1) in the texel's tangent
// frame (model.cpp).
void rotated_frame(double a, double b, double f[9]);

namespace microfacet_model {
constexpr int kSlot = 4;  // search variables of the specular part
void bounds(const Bounds& b, std::vector<double>& lo, std::vector<double>& hi);
void unpack(const double* slot, Params& p);
void pack(const Params& p, double* slot);
// texels.csv columns of the specular part and their values (physical: alpha, not ln alpha).
std::vector<std::string> columns();
std::vector<double> values(const Params& p);
void set_values(const double* v, Params& p);
// F0 and alpha to start LM from, given the texel's samples and p.rho_d: alpha 0.3 and the
// F0 that puts the specular term through the brightest sample above the diffuse level.
void initial_guess(const TexelData& t, Params& p);
}  // namespace microfacet_model

// E(x) and the residuals for the microfacet family, in double precision (no single-precision
// kernel: DE selects by this too). The model of sample j is w_j (rho_d / pi + s_c(j)) with
// s_c = g (x^5 + F0_c (1 - x^5)), g = D G / (4 cos_i cos_o) and x = 1 - wo'.wm in the fitted
// frame, and w_j the irradiance ratio (1 without a normal offset): Microfacet::eval, split so
// that rho_d and F0 enter linearly.
class MicrofacetObjective {
 public:
  MicrofacetObjective(const TexelData& t, const ModelSpec& m) : t_(t), spec_(m) {}
  double value(const double* x, double* rho_out) const;
  // Analytic columns for rho_d and F0, central differences (step 1e-6) for ln alpha and the
  // normal offset.
  void residuals(const double* x, double* r, double* jac) const;

 private:
  // g, g x^5 and w per sample at p into g_, gx5_, w_; the closed-form rho_d / pi given them
  // and F0, in [0, 1 / pi].
  void terms(const Params& p) const;
  void project_rho(const Vec3& f0, double rho_pi[3]) const;
  // Residuals at x (rho_d projected if the spec says so).
  void residuals_at(const double* x, double* r) const;

  const TexelData& t_;
  ModelSpec spec_;
  mutable std::vector<double> g_, gx5_, w_;
};

}  // namespace cider::fit
