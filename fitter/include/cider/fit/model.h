#pragma once
// The fitter's reflectance model and objective (paper, sections 2.1 and 4.2):
//
//   f_r(wi, wo) = rho_d / pi + sum_k max(0, Cx_k wi.x wo.x + Cy_k wi.y wo.y + Cz_k wi.z wo.z)^n_k
//   E(x) = sum_j sum_c (I_c(j) - f_c(wi_j, wo_j))^2                          (paper eq. 7)
//
// f_r is cider::Lafortune (cider/lafortune.h), the one definition the renderer shades with;
// the objective's vectorised kernels (objective_kernels.h, objective_f32.h) are tested
// against it. The search vector x (box-bounded, see Bounds) holds, in order:
//   rho_d r, g, b                  (omitted when the diffuse term is projected out)
//   per lobe: Cx, Cy, Cz, ln n     (n searched on a log scale)
//   normal offset a, b             (with normals: n' = normalize(a t + b b + n), |a|,|b| <= tan theta_max)
// With normals the model predicts a sample as f_r(R wi, R wo) (R wi).z / wi.z (R: the frame
// of n'): the samples were divided by the irradiance at the given normal (predict_sample).
// Numerics: n ln base is capped at Lafortune::kLogCap, so no point inside the bounds
// overflows; no NaN for any finite x.
//
// The microfacet family (ModelSpec::family, cider/microfacet.h) fills the one lobe's slot
// with its specular part: F0 r, g, b and ln alpha (microfacet_model.cpp).
#include <array>
#include <memory>
#include <string>
#include <vector>

#include "cider/fit/texel.h"
#include "cider/lafortune.h"
#include "cider/reflectance.h"

namespace cider::fit {
namespace kernels {
class SamplesF32;
}
class MicrofacetObjective;

struct ModelSpec {
  Family family = Family::Lafortune;  // microfacet: one specular lobe (lobes = 1)
  int lobes = 2;                 // K = 1 or 2 (up to Lafortune::kMaxModelLobes)
  bool normals = false;          // co-estimate the normal (2 extra parameters)
  bool project_diffuse = false;  // solve rho_d in closed form given the lobes (variable projection)
  // Plausible lobes (Lafortune; the microfacet lobe is normalised and needs no bound): each
  // lobe's peak max(|Cx|,|Cy|,|Cz|)^n is held at most (n + 2) / (2 pi),
  // the peak of a normalised cosine lobe of albedo 1, by clamping each |C| component to
  // ((n + 2) / (2 pi))^(1/n) (in unpack). Without
  // it a lobe can grow without bound towards directions no sample constrains (|Cx| > Cz
  // grows towards grazing), and re-renders show spikes there (docs/fitting.md). Off in the
  // presets (it costs jDE recovery accuracy on sharp lobes, see docs/fitting.md); on in
  // `cider run` and `cider sweep`.
  bool peak_bound = false;

  int dim() const { return (project_diffuse ? 0 : 3) + 4 * lobes + (normals ? 2 : 0); }
  int lobe_offset(int k) const { return (project_diffuse ? 0 : 3) + 4 * k; }
  int normal_offset() const { return (project_diffuse ? 0 : 3) + 4 * lobes; }
  std::string describe() const;
};

struct Bounds {
  double rho_lo = 0.0, rho_hi = 1.0;
  double c_lo = -1.5, c_hi = 1.5;
  double n_lo = 1.0, n_hi = 1e4;       // searched as ln n
  double normal_max_deg = 20.0;        // |a|, |b| <= tan(normal_max_deg)
  double f0_lo = 0.0, f0_hi = 1.0;     // microfacet: Fresnel reflectance at normal incidence
  double alpha_lo = Microfacet::kMinAlpha, alpha_hi = 1.0;  // microfacet: GGX alpha, searched as ln alpha
  void lower_upper(const ModelSpec& m, std::vector<double>& lo, std::vector<double>& hi) const;
  void validate(const std::string& source) const;
};

// Physical parameters of one texel: its BRDF (rho_d and, for the Lafortune family,
// lobe_count lobes; for the microfacet family f0 and alpha) and the offset of its normal.
struct Params : Lafortune {
  Family family = Family::Lafortune;
  Vec3 f0{0.0};       // microfacet only
  double alpha = 1;   // microfacet only
  double normal_a = 0, normal_b = 0;  // tangent-plane offset of the normal (0 = given normal)
  Microfacet microfacet() const { return {rho_d, f0, alpha}; }
  // The parameters of a BRDF of either family (no normal offset), and back.
  static Params of(const Reflectance& r);
  Reflectance reflectance() const;
  // f_r in the fitted frame (local directions of that frame).
  Vec3 eval_local(const Vec3& wi, const Vec3& wo) const {
    return family == Family::Lafortune ? eval(wi, wo) : microfacet().eval(wi, wo);
  }
  double normal_theta() const;        // polar angle of the fitted normal from the given one, rad
  double normal_phi() const;          // its azimuth in the tangent frame, rad
  std::array<double, 3> normal_local() const;  // the fitted normal in the given tangent frame
};

// Unpacks x (for a projected model rho is left 0: call Objective::value to fill it). With
// peak_bound, lobes beyond the bound come out scaled onto it.
Params unpack(const ModelSpec& m, const double* x);
void pack(const ModelSpec& m, const Params& p, double* x);

// f_r for one direction pair in the tangent frame of the given normal: Lafortune::eval in
// the frame of the fitted normal.
std::array<double, 3> eval_brdf(const Params& p, const double wi[3], const double wo[3]);
// How well a texel's samples saw each fitted lobe: per lobe, its largest value over the
// samples as a fraction of Lafortune::lobe_peak. A lobe near 0 was fitted where no sample looked: its
// shape is extrapolated.
std::vector<double> lobe_coverage(const Params& p, const TexelData& t);

// What the objective compares a sample with: f_r times the irradiance ratio
// cos(fitted normal, wi) / wi.z (1 without a normal offset). Samples are reflectance
// divided by the irradiance at the given normal (z), while the light arrives at the true one.
std::array<double, 3> predict_sample(const Params& p, const double wi[3], const double wo[3]);

// The objective over one texel's samples. Evaluation is vectorised (objective_kernels.cpp).
// With sample weights (TexelData::weight, s_j) every residual is s_j (I_c(j) - f_c(j)), so E
// is the weighted least-squares sum_j s_j^2 |I(j) - f(j)|^2 and the projected rho_d its
// weighted solution.
class Objective {
 public:
  Objective(const TexelData& t, ModelSpec m);
  ~Objective();
  const ModelSpec& spec() const { return spec_; }
  size_t samples() const { return n_; }

  // E(x). For a projected model, `rho_out` (if given) receives the closed-form rho_d.
  double value(const double* x, double* rho_out = nullptr) const;
  // E(x) in single precision (objective_f32.h: one register of lanes; relative error ~1e-4 near the
  // optimum, up to ~2e-3 where a lobe with n near 1e4 dominates): for differential
  // evolution's selection, not for reported values.
  double value_f32(const double* x, double* rho_out = nullptr) const;
  // Residuals r_{3j+c} = I_c(j) - f_c(j) (size 3 N) and, if jac != nullptr, the Jacobian
  // d r / d x, column-major (3N x dim, as opt::Residuals), analytic (normal columns included); only lobes the
  // peak bound scales at x use central differences.
  void residuals(const double* x, double* r, double* jac = nullptr) const;
  uint64_t evaluations() const { return evals_; }

 private:
  // The microfacet family's objective (microfacet_model.cpp), null for Lafortune.
  std::unique_ptr<MicrofacetObjective> microfacet_;
  // The lobe sum into spec_buf_ (with the derivative arrays into d when not null) and, with
  // normals, the per-sample factor into valid_buf_; returns the factor, or null (all 1).
  const double* lobe_terms(const Params& p, double* d) const;
  // The closed-form rho_d / pi given spec_buf_ and the factor (variable projection), in [0, 1/pi].
  void project_rho(const double* w, double rho_pi[3]) const;

  ModelSpec spec_;
  size_t n_;
  const TexelData& t_;
  std::vector<double> px_, py_, pz_;  // wi * wo per axis, precomputed for the given normal
  // The observations the residuals use: t_'s, or with sample weights s_j I_c(j) (weighted_I_).
  std::array<const double*, 3> I_{};
  std::vector<double> weighted_I_;
  mutable std::vector<double> spec_buf_, valid_buf_, grad_buf_;
  mutable std::unique_ptr<kernels::SamplesF32> f32_;  // built on the first value_f32
  mutable uint64_t evals_ = 0;
};

// BRDF-space error between two parameter sets: RMS over a fixed set of direction pairs of
// f_a - f_b (all channels), and the same relative to the RMS of f_b. Robust to parameter
// ambiguities (e.g. lobe order, or C and n trading off where there are no samples).
struct BrdfError {
  double rms = 0, relative = 0;
};
BrdfError brdf_error(const Params& fitted, const Params& truth);
// The direction pairs used: a fixed stratified set over the upper hemisphere x hemisphere.
const std::vector<std::array<double, 6>>& brdf_error_directions();

}  // namespace cider::fit
