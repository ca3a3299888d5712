// The fitter's view of the Lafortune family (family_model.h): per lobe Cx, Cy, Cz and ln n,
// the peak bound, the LM start and the texels.csv columns. Its objective is model.cpp's
// Objective with the vectorised kernels.
#include <algorithm>
#include <cmath>
#include <numbers>

#include "family_model.h"

namespace cider::fit {
namespace lafortune_model {
namespace {
constexpr double kPi = std::numbers::pi;
// ln of the largest |C| component a lobe of exponent n may have: ln((n + 2) / (2 pi)) / n.
double peak_log_limit(double n) { return std::log((n + 2) / (2 * kPi)) / n; }
}  // namespace

bool beyond_peak(const ModelSpec& m, const double* l) {
  if (!m.peak_bound) return false;
  double mx = std::max({std::abs(l[0]), std::abs(l[1]), std::abs(l[2])});
  return mx > 0 && std::log(mx) > peak_log_limit(std::exp(l[3]));
}

namespace {
std::string describe(const ModelSpec& m) { return std::to_string(m.lobes) + (m.lobes == 1 ? " lobe" : " lobes"); }

void validate(const ModelSpec&, const std::string&) {}  // FitSettings::validate checks 1 or 2 lobes

void bounds(const ModelSpec& m, const Bounds& b, std::vector<double>& lo, std::vector<double>& hi) {
  for (int k = 0; k < m.lobes; ++k) {
    for (int c = 0; c < 3; ++c) {
      lo.push_back(b.c_lo);
      hi.push_back(b.c_hi);
    }
    lo.push_back(std::log(b.n_lo));
    hi.push_back(std::log(b.n_hi));
  }
}

void unpack(const ModelSpec& m, const double* x, Params& p) {
  p.family = Family::Lafortune;
  p.lobe_count = m.lobes;
  for (int k = 0; k < m.lobes; ++k) {
    const double* l = x + m.lobe_offset(k);
    p.lobes[k] = {l[0], l[1], l[2], std::exp(l[3])};
    if (beyond_peak(m, l)) {
      // Each component is clamped to the bound on its own (not C scaled as a whole): the
      // map stays separable, flat only along the clamped components, like a box bound,
      // which differential evolution handles well (scaling C as a whole bent the valley of
      // sharp lobes and stalled jDE at the bound).
      LafortuneLobe& q = p.lobes[k];
      const double lim = std::exp(peak_log_limit(q.n));
      q.cx = std::clamp(q.cx, -lim, lim);
      q.cy = std::clamp(q.cy, -lim, lim);
      q.cz = std::clamp(q.cz, -lim, lim);
    }
  }
}

void pack(const ModelSpec& m, const Params& p, double* x) {
  for (int k = 0; k < m.lobes; ++k) {
    double* l = x + m.lobe_offset(k);
    const LafortuneLobe& q = k < p.lobe_count ? p.lobes[k] : LafortuneLobe{};
    l[0] = q.cx;
    l[1] = q.cy;
    l[2] = q.cz;
    l[3] = std::log(q.n);
  }
}

std::vector<std::string> columns(const ModelSpec& m) {
  std::vector<std::string> c;
  for (int k = 0; k < m.lobes; ++k)
    for (const char* f : {"_cx", "_cy", "_cz", "_n"}) c.push_back(std::string(1, 'l').append(std::to_string(k)).append(f));
  return c;
}

std::vector<double> values(const ModelSpec& m, const Params& p) {
  std::vector<double> v;
  for (int k = 0; k < m.lobes; ++k) {
    const LafortuneLobe& l = p.lobes[k];
    v.insert(v.end(), {l.cx, l.cy, l.cz, l.n});
  }
  return v;
}

void set_values(const ModelSpec& m, const double* v, Params& p) {
  p.family = Family::Lafortune;
  p.lobe_count = m.lobes;
  for (int k = 0; k < m.lobes; ++k) p.lobes[k] = {v[4 * k], v[4 * k + 1], v[4 * k + 2], v[4 * k + 3]};
}

void initial_guess(const TexelData& t, const ModelSpec& m, Params& p) {
  p.family = Family::Lafortune;
  p.lobe_count = m.lobes;
  double peak = 0, peak_v = 0;
  for (size_t j = 0; j < t.size(); ++j) {
    double res = (t.r[j] + t.g[j] + t.b[j]) / 3 - (p.rho_d[0] + p.rho_d[1] + p.rho_d[2]) / (3 * kPi);
    double v = -t.wix[j] * t.wox[j] - t.wiy[j] * t.woy[j] + t.wiz[j] * t.woz[j];  // Phong-like base for C = 1
    if (res > peak && v > 0.05) {
      peak = res;
      peak_v = v;
    }
  }
  const double exps[2] = {20.0, 5.0}, share[2] = {1.0, 0.3};
  for (int k = 0; k < m.lobes; ++k) {
    double e = exps[k % 2], c;
    if (peak > 0 && peak_v > 0) c = std::pow(share[k % 2] * peak, 1.0 / e) / peak_v;
    else c = std::pow(0.1 * (e + 2) / (2 * kPi), 1.0 / e);
    c = std::clamp(c, 0.05, 1.45);
    p.lobes[k] = {-c, -c, c, e};
  }
}

}  // namespace
}  // namespace lafortune_model

const FamilyModel& lafortune_family() {
  namespace m = lafortune_model;
  static const FamilyModel row{Family::Lafortune, m::describe, m::validate, m::bounds,     m::unpack,
                               m::pack,     m::columns,  m::values,   m::set_values, m::initial_guess};
  return row;
}

}  // namespace cider::fit
