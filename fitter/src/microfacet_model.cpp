#include "microfacet_model.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "cider/error.h"
#include "cider/fit/sample_weights.h"
#include "cider/trowbridge_reitz.h"
#include "family_model.h"

namespace cider::fit {
namespace {
constexpr double kPi = std::numbers::pi;
constexpr double kInvPi = 1.0 / std::numbers::pi;
}  // namespace

namespace microfacet_model {
namespace {

std::string describe(const ModelSpec&) { return "microfacet (GGX)"; }

void validate(const ModelSpec& m, const std::string& source) {
  if (m.lobes != 1)
    throw Error(source, "the microfacet family has one specular lobe (lobes must be 1, not " + std::to_string(m.lobes) + ")");
}

void bounds(const ModelSpec&, const Bounds& b, std::vector<double>& lo, std::vector<double>& hi) {
  for (int c = 0; c < 3; ++c) {
    lo.push_back(b.f0_lo);
    hi.push_back(b.f0_hi);
  }
  lo.push_back(std::log(b.alpha_lo));
  hi.push_back(std::log(b.alpha_hi));
}

void unpack(const ModelSpec& m, const double* x, Params& p) {
  const double* slot = x + m.lobe_offset(0);
  p.family = Family::Microfacet;
  p.lobe_count = 0;
  p.f0 = {slot[0], slot[1], slot[2]};
  p.alpha = std::exp(slot[3]);
}

void pack(const ModelSpec& m, const Params& p, double* x) {
  double* slot = x + m.lobe_offset(0);
  for (int c = 0; c < 3; ++c) slot[c] = p.f0[c];
  slot[3] = std::log(p.alpha);
}

std::vector<std::string> columns(const ModelSpec&) { return {"f0_r", "f0_g", "f0_b", "alpha"}; }
std::vector<double> values(const ModelSpec&, const Params& p) { return {p.f0.x, p.f0.y, p.f0.z, p.alpha}; }
void set_values(const ModelSpec&, const double* v, Params& p) {
  p.family = Family::Microfacet;
  p.lobe_count = 0;
  p.f0 = {v[0], v[1], v[2]};
  p.alpha = v[3];
}

// alpha 0.3 and the F0 that puts the specular term through the brightest sample above the
// diffuse level (p.rho_d is given).
void initial_guess(const TexelData& t, const ModelSpec&, Params& p) {
  p.family = Family::Microfacet;
  p.lobe_count = 0;
  p.alpha = 0.3;
  const TrowbridgeReitz tr(p.alpha);
  double f0 = 0.04;
  double best = 0;
  for (size_t j = 0; j < t.size(); ++j) {
    const Vec3 wi{t.wix[j], t.wiy[j], t.wiz[j]}, wo{t.wox[j], t.woy[j], t.woz[j]};
    const double excess = (t.r[j] + t.g[j] + t.b[j]) / 3 - (p.rho_d.x + p.rho_d.y + p.rho_d.z) / (3 * kPi);
    if (!(excess > best) || !(wi.z > 0) || !(wo.z > 0)) continue;
    const Vec3 wm = glm::normalize(wi + wo);
    const double g = tr.D(wm) * tr.G(wo, wi) / (4 * wi.z * wo.z);
    if (!(g > 0)) continue;
    best = excess;
    f0 = excess / g;
  }
  p.f0 = Vec3(std::clamp(f0, 0.01, 1.0));
}

}  // namespace
}  // namespace microfacet_model

const FamilyModel& microfacet_family() {
  namespace m = microfacet_model;
  static const FamilyModel row{Family::Microfacet, m::describe, m::validate, m::bounds,     m::unpack,
                               m::pack,     m::columns,  m::values,   m::set_values, m::initial_guess};
  return row;
}

MicrofacetObjective::MicrofacetObjective(const TexelData& t, const ModelSpec& m) : t_(t), spec_(m) {
  I_ = {t.r.data(), t.g.data(), t.b.data()};
  if (t.weight.empty()) return;
  const size_t n = t.size();
  weighted_I_ = weighted_observations(t);
  I_ = {weighted_I_.data(), weighted_I_.data() + n, weighted_I_.data() + 2 * n};
}

void MicrofacetObjective::terms(const Params& p) const {
  const size_t n = t_.size();
  g_.resize(n);
  gx5_.resize(n);
  w_.resize(n);
  double f[9];
  const bool rotate = spec_.normals;
  if (rotate) rotated_frame(p.normal_a, p.normal_b, f);
  const TrowbridgeReitz tr(p.alpha);
  for (size_t j = 0; j < n; ++j) {
    Vec3 wi{t_.wix[j], t_.wiy[j], t_.wiz[j]}, wo{t_.wox[j], t_.woy[j], t_.woz[j]};
    const double wi_z = wi.z;
    if (rotate) {
      wi = in_frame(f, wi);
      wo = in_frame(f, wo);
    }
    g_[j] = gx5_[j] = w_[j] = 0.0;
    if (!(wi.z > 0) || !(wo.z > 0)) continue;  // below the fitted horizon: f_r = 0
    w_[j] = (rotate ? wi.z / wi_z : 1.0) * (t_.weight.empty() ? 1.0 : t_.weight[j]);  // (n' . wi) / wi.z
    Vec3 wm = wi + wo;
    const double len2 = glm::dot(wm, wm);
    if (!(len2 > 0)) continue;
    wm /= std::sqrt(len2);
    const double g = tr.D(wm) * tr.G(wo, wi) / (4.0 * wi.z * wo.z);
    const double x = std::clamp(1.0 - glm::dot(wo, wm), 0.0, 1.0), x2 = x * x;
    g_[j] = g;
    gx5_[j] = g * (x2 * x2 * x);
  }
}

void MicrofacetObjective::project_rho(const Vec3& f0, double rho_pi[3]) const {
  const auto& I = I_;
  double ww = 0, wr[3] = {0, 0, 0};
  for (size_t j = 0; j < t_.size(); ++j) {
    ww += w_[j] * w_[j];
    for (int c = 0; c < 3; ++c) wr[c] += w_[j] * (I[c][j] - w_[j] * (gx5_[j] + f0[c] * (g_[j] - gx5_[j])));
  }
  for (int c = 0; c < 3; ++c) rho_pi[c] = ww > 0 ? std::clamp(wr[c] / ww, 0.0, kInvPi) : 0.0;
}

void MicrofacetObjective::residuals_at(const double* x, double* r, double rho_pi[3]) const {
  const Params p = unpack(spec_, x);
  terms(p);
  for (int c = 0; c < 3; ++c) rho_pi[c] = p.rho_d[c] * kInvPi;
  if (spec_.project_diffuse) project_rho(p.f0, rho_pi);
  const auto& I = I_;
  for (size_t j = 0; j < t_.size(); ++j)
    for (int c = 0; c < 3; ++c)
      r[3 * j + c] = I[c][j] - w_[j] * (rho_pi[c] + gx5_[j] + p.f0[c] * (g_[j] - gx5_[j]));
}

double MicrofacetObjective::value(const double* x, double* rho_out) const {
  r_.resize(3 * t_.size());
  double rho_pi[3];
  residuals_at(x, r_.data(), rho_pi);
  if (spec_.project_diffuse && rho_out)
    for (int c = 0; c < 3; ++c) rho_out[c] = rho_pi[c] * kPi;
  double e = 0;
  for (double v : r_) e += v * v;
  return e;
}

void MicrofacetObjective::residuals(const double* x, double* r, double* jac) const {
  double rho_pi[3];
  residuals_at(x, r, rho_pi);
  if (!jac) return;
  const int D = spec_.dim();
  const size_t n = t_.size(), M = 3 * n;
  std::fill(jac, jac + M * size_t(D), 0.0);
  // terms() hold x's values (residuals_at just computed them).
  if (!spec_.project_diffuse)
    for (int c = 0; c < 3; ++c)
      for (size_t j = 0; j < n; ++j) jac[c * M + 3 * j + c] = -w_[j] * kInvPi;
  const int slot = spec_.lobe_offset(0);
  for (int c = 0; c < 3; ++c)
    for (size_t j = 0; j < n; ++j) jac[size_t(slot + c) * M + 3 * j + c] = -w_[j] * (g_[j] - gx5_[j]);
  std::vector<int> fd_cols = {slot + 3};  // ln alpha
  if (spec_.normals) fd_cols.insert(fd_cols.end(), {spec_.normal_offset(), spec_.normal_offset() + 1});
  std::vector<double> xp(x, x + D), rp(M), rm(M);
  for (int col : fd_cols) {
    const double h = 1e-6;
    xp[size_t(col)] = x[col] + h;
    residuals_at(xp.data(), rp.data(), rho_pi);
    xp[size_t(col)] = x[col] - h;
    residuals_at(xp.data(), rm.data(), rho_pi);
    xp[size_t(col)] = x[col];
    for (size_t i = 0; i < M; ++i) jac[size_t(col) * M + i] = (rp[i] - rm[i]) / (2 * h);
  }
}

}  // namespace cider::fit
