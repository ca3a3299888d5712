#include "cider/fit/model.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <random>

#include "cider/error.h"
#include "cider/fit/sample_weights.h"
#include "objective_f32.h"
#include "family_model.h"
#include "microfacet_model.h"
#include "objective_kernels.h"

namespace cider::fit {
namespace {
constexpr double kPi = std::numbers::pi;
constexpr double kInvPi = 1.0 / std::numbers::pi;
}  // namespace

void rotated_frame(double a, double b, double f[9]) {
  double inv = 1.0 / std::sqrt(a * a + b * b + 1.0);
  double nx = a * inv, ny = b * inv, nz = inv;
  // t' = normalize(x - (x . n') n')
  double tx = 1 - nx * nx, ty = -nx * ny, tz = -nx * nz;
  double tl = 1.0 / std::sqrt(tx * tx + ty * ty + tz * tz);
  tx *= tl; ty *= tl; tz *= tl;
  double bx = ny * tz - nz * ty, by = nz * tx - nx * tz, bz = nx * ty - ny * tx;
  const double v[9] = {tx, ty, tz, bx, by, bz, nx, ny, nz};
  std::copy(v, v + 9, f);
}

namespace {

// d f / d a and d f / d b of rotated_frame (same layout), analytically: with
// s = |(a, b, 1)|, dn'/da = (e_x - n'_x n') / s, dn'/db = (e_y - n'_y n') / s; for
// u = e_x - n'_x n', t' = u / |u|, dt' = (du - t' (t' . du)) / |u|; b' = n' x t'.
void rotated_frame_derivatives(double a, double b, double da[9], double db[9]) {
  using V = std::array<double, 3>;
  auto dot = [](const V& x, const V& y) { return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]; };
  auto cross = [](const V& x, const V& y) {
    return V{x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]};
  };
  const double s = std::sqrt(a * a + b * b + 1.0);
  const V n{a / s, b / s, 1.0 / s};
  const V u{1 - n[0] * n[0], -n[0] * n[1], -n[0] * n[2]};
  const double ul = std::sqrt(dot(u, u));
  const V t{u[0] / ul, u[1] / ul, u[2] / ul};
  for (int which = 0; which < 2; ++which) {
    const int axis = which;  // e_x for a, e_y for b
    V dn;
    for (int c = 0; c < 3; ++c) dn[c] = ((c == axis ? 1.0 : 0.0) - n[axis] * n[c]) / s;
    V du;
    for (int c = 0; c < 3; ++c) du[c] = -dn[0] * n[c] - n[0] * dn[c];
    const double tdu = dot(t, du);
    V dt;
    for (int c = 0; c < 3; ++c) dt[c] = (du[c] - t[c] * tdu) / ul;
    const V c1 = cross(dn, t), c2 = cross(n, dt);
    double* out = which == 0 ? da : db;
    for (int c = 0; c < 3; ++c) {
      out[c] = dt[c];
      out[3 + c] = c1[c] + c2[c];
      out[6 + c] = dn[c];
    }
  }
}

kernels::Lobes kernel_lobes(const Params& p) {
  kernels::Lobes l;
  l.count = p.lobe_count;
  for (int k = 0; k < p.lobe_count; ++k) {
    l.cx[k] = p.lobes[k].cx;
    l.cy[k] = p.lobes[k].cy;
    l.cz[k] = p.lobes[k].cz;
    l.n[k] = p.lobes[k].n;
  }
  return l;
}
}  // namespace

std::string ModelSpec::describe() const {
  return family_model(family).describe(*this) + (normals ? " + normal" : "") + (project_diffuse ? ", rho_d projected" : "");
}

void Bounds::lower_upper(const ModelSpec& m, std::vector<double>& lo, std::vector<double>& hi) const {
  lo.clear();
  hi.clear();
  if (!m.project_diffuse)
    for (int c = 0; c < 3; ++c) {
      lo.push_back(rho_lo);
      hi.push_back(rho_hi);
    }
  family_model(m.family).bounds(m, *this, lo, hi);
  if (m.normals) {
    double t = std::tan(normal_max_deg * kPi / 180.0);
    for (int c = 0; c < 2; ++c) {
      lo.push_back(-t);
      hi.push_back(t);
    }
  }
}

void Bounds::validate(const std::string& source) const {
  if (!(rho_lo >= 0 && rho_lo <= rho_hi && rho_hi <= 1)) throw Error(source, "rho_d bounds must satisfy 0 <= lo <= hi <= 1");
  if (!(c_lo <= c_hi) || !std::isfinite(c_lo) || !std::isfinite(c_hi)) throw Error(source, "C bounds must be finite with lo <= hi");
  if (!(n_lo >= 0.5 && n_lo <= n_hi && n_hi <= 1e5)) throw Error(source, "n bounds must satisfy 0.5 <= lo <= hi <= 1e5");
  if (!(normal_max_deg >= 0 && normal_max_deg < 80)) throw Error(source, "normal_max_deg must be in [0, 80)");
  if (!(f0_lo >= 0 && f0_lo <= f0_hi && f0_hi <= 1)) throw Error(source, "F0 bounds must satisfy 0 <= lo <= hi <= 1");
  if (!(alpha_lo >= Microfacet::kMinAlpha && alpha_lo <= alpha_hi && alpha_hi <= 1))
    throw Error(source, "alpha bounds must satisfy " + std::to_string(Microfacet::kMinAlpha) + " <= lo <= hi <= 1");
}

Params Params::of(const Reflectance& r) {
  Params p;
  p.family = r.family;
  if (r.family == Family::Lafortune) {
    static_cast<Lafortune&>(p) = r.lafortune;
  } else {
    p.rho_d = r.microfacet.rho_d;
    p.f0 = r.microfacet.f0;
    p.alpha = r.microfacet.alpha;
  }
  return p;
}

Reflectance Params::reflectance() const {
  return family == Family::Lafortune ? Reflectance::of(Lafortune(*this)) : Reflectance::of(microfacet());
}

double Params::normal_theta() const { return std::atan(std::sqrt(normal_a * normal_a + normal_b * normal_b)); }
double Params::normal_phi() const { return std::atan2(normal_b, normal_a); }
std::array<double, 3> Params::normal_local() const {
  const double inv = 1.0 / std::sqrt(normal_a * normal_a + normal_b * normal_b + 1.0);
  return {normal_a * inv, normal_b * inv, inv};
}

Params unpack(const ModelSpec& m, const double* x) {
  Params p;
  if (!m.project_diffuse)
    for (int c = 0; c < 3; ++c) p.rho_d[c] = x[c];
  family_model(m.family).unpack(m, x, p);
  if (m.normals) {
    p.normal_a = x[m.normal_offset()];
    p.normal_b = x[m.normal_offset() + 1];
  }
  return p;
}

void pack(const ModelSpec& m, const Params& p, double* x) {
  if (!m.project_diffuse)
    for (int c = 0; c < 3; ++c) x[c] = p.rho_d[c];
  family_model(m.family).pack(m, p, x);
  if (m.normals) {
    x[m.normal_offset()] = p.normal_a;
    x[m.normal_offset() + 1] = p.normal_b;
  }
}

std::array<double, 3> eval_brdf(const Params& p, const double wi_in[3], const double wo_in[3]) {
  Vec3 wi{wi_in[0], wi_in[1], wi_in[2]}, wo{wo_in[0], wo_in[1], wo_in[2]};
  if (p.normal_a != 0 || p.normal_b != 0) {
    double f[9];
    rotated_frame(p.normal_a, p.normal_b, f);
    wi = in_frame(f, wi);
    wo = in_frame(f, wo);
  }
  const Vec3 v = p.eval_local(wi, wo);
  return {v.x, v.y, v.z};
}

std::vector<double> lobe_coverage(const Params& p, const TexelData& t) {
  std::vector<double> out;
  for (int k = 0; k < p.lobe_count; ++k) {
    Params one = p;  // lobe k alone, in the fitted frame
    one.rho_d = Vec3(0.0);
    one.lobe_count = 1;
    one.lobes[0] = p.lobes[k];
    double best = 0;
    for (size_t j = 0; j < t.size(); ++j) {
      const double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
      best = std::max(best, eval_brdf(one, wi, wo)[0]);
    }
    out.push_back(best > 0 ? std::min(1.0, best / Lafortune::lobe_peak(p.lobes[k])) : 0.0);
  }
  return out;
}

std::array<double, 3> predict_sample(const Params& p, const double wi[3], const double wo[3]) {
  auto f = eval_brdf(p, wi, wo);
  if (p.normal_a == 0 && p.normal_b == 0) return f;
  const auto n = p.normal_local();
  const double ratio = (n[0] * wi[0] + n[1] * wi[1] + n[2] * wi[2]) / wi[2];
  return {f[0] * ratio, f[1] * ratio, f[2] * ratio};
}

Objective::Objective(const TexelData& t, ModelSpec m) : spec_(m), n_(t.size()), t_(t) {
  if (m.family == Family::Microfacet) {  // its own objective; nothing below is used
    microfacet_ = std::make_unique<MicrofacetObjective>(t, m);
    return;
  }
  px_.resize(n_);
  py_.resize(n_);
  pz_.resize(n_);
  for (size_t j = 0; j < n_; ++j) {
    px_[j] = t.wix[j] * t.wox[j];
    py_[j] = t.wiy[j] * t.woy[j];
    pz_[j] = t.wiz[j] * t.woz[j];
  }
  spec_buf_.resize(n_);
  valid_buf_.resize(n_);
  I_ = {t.r.data(), t.g.data(), t.b.data()};
  if (!t.weight.empty()) {  // residuals s_j (I_j - f_j): the data scaled here, the model by the factor
    weighted_I_ = weighted_observations(t);
    I_ = {weighted_I_.data(), weighted_I_.data() + n_, weighted_I_.data() + 2 * n_};
  }
}

const double* Objective::lobe_terms(const Params& p, double* d) const {
  const kernels::Lobes l = kernel_lobes(p);
  double* spec = spec_buf_.data();
  if (!spec_.normals) {
    if (d)
      kernels::lobe_sum_jacobian(n_, px_.data(), py_.data(), pz_.data(), l, Lafortune::kLogCap, spec, d);
    else
      kernels::lobe_sum(n_, px_.data(), py_.data(), pz_.data(), l, Lafortune::kLogCap, spec);
    return t_.weight.empty() ? nullptr : t_.weight.data();
  }
  double f[9];
  rotated_frame(p.normal_a, p.normal_b, f);
  double* w = valid_buf_.data();
  if (d) {
    double fa[9], fb[9];
    rotated_frame_derivatives(p.normal_a, p.normal_b, fa, fb);
    kernels::lobe_sum_rotated_jacobian(n_, t_.wix.data(), t_.wiy.data(), t_.wiz.data(), t_.wox.data(), t_.woy.data(),
                                       t_.woz.data(), f, fa, fb, l, Lafortune::kLogCap, spec, w, d);
  } else {
    kernels::lobe_sum_rotated(n_, t_.wix.data(), t_.wiy.data(), t_.wiz.data(), t_.wox.data(), t_.woy.data(),
                              t_.woz.data(), f, l, Lafortune::kLogCap, spec, w);
  }
  if (!t_.weight.empty()) {  // the sample weight times the irradiance ratio, and its derivatives
    const double* s = t_.weight.data();
    for (size_t j = 0; j < n_; ++j) w[j] *= s[j];
    if (d)
      for (int e = 0; e < 2; ++e) {
        double* dw = d + (4 * size_t(p.lobe_count) + 2 + size_t(e)) * n_;
        for (size_t j = 0; j < n_; ++j) dw[j] *= s[j];
      }
  }
  return w;
}

void Objective::project_rho(const double* w, double rho_pi[3]) const {
  kernels::diffuse_projection(n_, I_[0], I_[1], I_[2], spec_buf_.data(), w, rho_pi);
  for (int c = 0; c < 3; ++c) rho_pi[c] = std::clamp(rho_pi[c], 0.0, kInvPi);  // rho_d in [0, 1]
}

double Objective::value(const double* x, double* rho_out) const {
  ++evals_;
  if (microfacet_) return microfacet_->value(x, rho_out);
  const Params p = unpack(spec_, x);
  const double* w = lobe_terms(p, nullptr);
  double rho_pi[3] = {p.rho_d[0] * kInvPi, p.rho_d[1] * kInvPi, p.rho_d[2] * kInvPi};
  if (spec_.project_diffuse) {
    project_rho(w, rho_pi);
    if (rho_out)
      for (int c = 0; c < 3; ++c) rho_out[c] = rho_pi[c] * kPi;
  }
  return kernels::squared_error(n_, I_[0], I_[1], I_[2], spec_buf_.data(), w, rho_pi);
}

Objective::~Objective() = default;

double Objective::value_f32(const double* x, double* rho_out) const {
  ++evals_;
  if (microfacet_) return microfacet_->value(x, rho_out);  // no single-precision kernel
  if (!f32_) f32_ = std::make_unique<kernels::SamplesF32>(t_);
  const Params p = unpack(spec_, x);
  double frame[9];
  if (spec_.normals) rotated_frame(p.normal_a, p.normal_b, frame);
  double rho_pi[3] = {p.rho_d[0] * kInvPi, p.rho_d[1] * kInvPi, p.rho_d[2] * kInvPi};
  const double e = kernels::objective_f32(*f32_, kernel_lobes(p), spec_.normals ? frame : nullptr, Lafortune::kLogCap,
                                          spec_.project_diffuse, rho_pi);
  if (spec_.project_diffuse && rho_out)
    for (int c = 0; c < 3; ++c) rho_out[c] = rho_pi[c] * kPi;
  return e;
}

void Objective::residuals(const double* x, double* r, double* jac) const {
  ++evals_;
  if (microfacet_) return microfacet_->residuals(x, r, jac);
  const int D = spec_.dim();
  const Params p = unpack(spec_, x);
  const size_t n = n_;
  double* d = nullptr;  // derivative arrays (objective_kernels.h)
  if (jac) {
    grad_buf_.resize((4 * size_t(p.lobe_count) + 4) * n);
    d = grad_buf_.data();
  }
  const double* w = lobe_terms(p, d);  // the model's factor per sample (null: 1, without normals)
  const double* spec = spec_buf_.data();
  double rho_pi[3] = {p.rho_d[0] * kInvPi, p.rho_d[1] * kInvPi, p.rho_d[2] * kInvPi};
  if (spec_.project_diffuse) project_rho(w, rho_pi);  // residuals at the closed-form rho_d
  for (size_t j = 0; j < n; ++j) {
    const double v = w ? w[j] : 1.0;
    for (int c = 0; c < 3; ++c) r[3 * j + c] = I_[c][j] - v * (rho_pi[c] + spec[j]);
  }
  if (jac) {
    // Column-major (3N x D). The three channels' rows share the lobe columns (grey lobes);
    // they differ in the rho column and, with normals, in the factor's derivative times the
    // channel's BRDF.
    const size_t M = 3 * n;
    std::fill(jac, jac + M * D, 0.0);
    if (!spec_.project_diffuse)
      for (int c = 0; c < 3; ++c)
        for (size_t j = 0; j < n; ++j) jac[c * M + 3 * j + c] = -(w ? w[j] : 1.0) * kInvPi;
    for (int k = 0; k < p.lobe_count; ++k)
      for (int q = 0; q < 4; ++q) {
        double* col = jac + size_t(spec_.lobe_offset(k) + q) * M;
        const double* dq = d + (4 * k + q) * n;
        for (size_t j = 0; j < n; ++j) {
          const double v = -(w ? w[j] : 1.0) * dq[j];
          col[3 * j] = v;
          col[3 * j + 1] = v;
          col[3 * j + 2] = v;
        }
      }
    if (spec_.normals) {
      const int K = p.lobe_count;
      for (int e = 0; e < 2; ++e) {
        double* col = jac + size_t(spec_.normal_offset() + e) * M;
        const double* ds = d + (4 * K + e) * n;
        const double* dw = d + (4 * K + 2 + e) * n;
        for (size_t j = 0; j < n; ++j)
          for (int c = 0; c < 3; ++c) col[3 * j + c] = -w[j] * ds[j] - dw[j] * (rho_pi[c] + spec[j]);
      }
    }
  }
  // Columns by central differences (step 1e-6): the lobes that the peak bound scales at x
  // (the analytic columns ignore the scaling's chain rule).
  std::vector<int> fd_cols;
  if (jac)
    for (int k = 0; k < spec_.lobes; ++k)
      if (lafortune_model::beyond_peak(spec_, x + spec_.lobe_offset(k)))
        for (int q = 0; q < 4; ++q) fd_cols.push_back(spec_.lobe_offset(k) + q);
  if (!fd_cols.empty()) {
    std::vector<double> xp(x, x + D), rp(3 * n_), rm(3 * n_);
    for (int col : fd_cols) {
      const double h = 1e-6;
      xp[col] = x[col] + h;
      residuals(xp.data(), rp.data(), nullptr);
      xp[col] = x[col] - h;
      residuals(xp.data(), rm.data(), nullptr);
      xp[col] = x[col];
      evals_ -= 2;
      for (size_t i = 0; i < 3 * n_; ++i) jac[size_t(col) * 3 * n_ + i] = (rp[i] - rm[i]) / (2 * h);
    }
  }
}

const std::vector<std::array<double, 6>>& brdf_error_directions() {
  static const std::vector<std::array<double, 6>> dirs = [] {
    // Deterministic on every platform: raw mt19937_64 bits, not std distributions.
    std::mt19937_64 g(20150122);
    auto u = [&] { return double(g() >> 11) * 0x1.0p-53; };
    auto hemi = [&](double max_theta) {
      double ct = 1 - u() * (1 - std::cos(max_theta)), st = std::sqrt(1 - ct * ct), ph = 2 * kPi * u();
      return std::array<double, 3>{st * std::cos(ph), st * std::sin(ph), ct};
    };
    std::vector<std::array<double, 6>> d;
    const double max_theta = 85.0 * kPi / 180.0;
    for (int i = 0; i < 2048; ++i) {
      auto wo = hemi(max_theta);
      std::array<double, 3> wi;
      if (i < 1024) {
        wi = hemi(max_theta);  // anywhere: diffuse and broad lobes
      } else {
        // Near the mirror direction (within 10 degrees): where sharp lobes live.
        double m[3] = {-wo[0], -wo[1], wo[2]};
        auto off = hemi(10.0 * kPi / 180.0);
        // Rotate `off` from +z to m (Duff et al. frame).
        double sign = std::copysign(1.0, m[2]), a = -1.0 / (sign + m[2]), b = m[0] * m[1] * a;
        double t[3] = {1 + sign * m[0] * m[0] * a, sign * b, -sign * m[0]}, bt[3] = {b, sign + m[1] * m[1] * a, -m[1]};
        for (int c = 0; c < 3; ++c) wi[c] = off[0] * t[c] + off[1] * bt[c] + off[2] * m[c];
        if (wi[2] <= 0.02) wi = hemi(max_theta);
      }
      d.push_back({wi[0], wi[1], wi[2], wo[0], wo[1], wo[2]});
    }
    return d;
  }();
  return dirs;
}

BrdfError brdf_error(const Params& fitted, const Params& truth) {
  Params a = fitted, b = truth;
  a.normal_a = a.normal_b = b.normal_a = b.normal_b = 0;  // compared in their own frames
  double se = 0, sb = 0;
  size_t n = 0;
  for (const auto& d : brdf_error_directions()) {
    auto fa = eval_brdf(a, &d[0], &d[3]);
    auto fb = eval_brdf(b, &d[0], &d[3]);
    for (int c = 0; c < 3; ++c) {
      se += (fa[c] - fb[c]) * (fa[c] - fb[c]);
      sb += fb[c] * fb[c];
      ++n;
    }
  }
  BrdfError e;
  e.rms = std::sqrt(se / n);
  e.relative = sb > 0 ? std::sqrt(se / sb) : e.rms;
  return e;
}

}  // namespace cider::fit
