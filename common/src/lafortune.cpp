#include "cider/lafortune.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>

#include "cider/error.h"

namespace cider {
namespace {
constexpr double kPi = std::numbers::pi;
constexpr double kInvPi = 1.0 / std::numbers::pi;

// cos^n lobe density around a unit axis: (n + 1) / (2 pi) * max(0, cos)^n.
double cosine_power_pdf(double cos_alpha, double n) {
  if (!(cos_alpha > 0)) return 0.0;
  return (n + 1.0) / (2.0 * kPi) * std::exp(n * std::log(cos_alpha));
}
}  // namespace

Lafortune::LobeAxes Lafortune::axes(const Vec3& wo) const {
  LobeAxes a;
  for (int k = 0; k < lobe_count; ++k) {
    a.s[k] = {lobes[k].cx * wo.x, lobes[k].cy * wo.y, lobes[k].cz * wo.z};
    // 1 - x <= exp(-x): skipping below 1 - 50/n is conservative and needs no exp.
    a.min_base[k] = std::max(0.0, 1.0 - kNegligibleLog / lobes[k].n);
  }
  return a;
}

Vec3 Lafortune::eval(const Vec3& wi, const Vec3& wo, const LobeAxes& a) const {
  if (!(wi.z > 0) || !(wo.z > 0)) return Vec3(0.0);
  double spec = 0;
  for (int k = 0; k < lobe_count; ++k) {
    double base = glm::dot(a.s[k], wi);
    if (base > a.min_base[k]) spec += lobe_power(base, lobes[k].n);
  }
  return rho_d * kInvPi + Vec3(spec);
}

Lafortune::Strategy Lafortune::strategy(const Vec3& wo) const {
  Strategy st;
  auto& prob = st.prob;
  auto& axis = st.axis;
  prob[0] = std::max(0.0, (rho_d.x + rho_d.y + rho_d.z) / 3.0);
  for (int k = 0; k < lobe_count; ++k) {
    const LafortuneLobe& l = lobes[k];
    Vec3 s{l.cx * wo.x, l.cy * wo.y, l.cz * wo.z};
    double len = glm::length(s);
    if (!(len > 0)) continue;
    axis[k] = s / len;
    // |s|^n bounds the lobe's peak (capped as the lobe is).
    double log_peak = std::min(l.n * std::log(len), kLogCap);
    prob[1 + k] = std::exp(log_peak) * 2.0 * kPi / (l.n + 2.0);
  }
  double total = 0;
  for (double p : prob) total += p;
  if (!(total > 0)) {  // black BRDF: fall back to cosine sampling so pdf stays defined
    prob.fill(0.0);
    prob[0] = 1.0;
    return st;
  }
  for (double& p : prob) p /= total;
  return st;
}

double Lafortune::pdf(const Strategy& st, const Vec3& wi) const {
  const auto& prob = st.prob;
  const auto& axis = st.axis;
  double p = wi.z > 0 ? prob[0] * wi.z * kInvPi : 0.0;
  for (int k = 0; k < lobe_count; ++k)
    if (prob[1 + k] > 0) p += prob[1 + k] * cosine_power_pdf(glm::dot(axis[k], wi), lobes[k].n);
  return p;
}

std::optional<BrdfSample> Lafortune::sample(const Strategy& st, const Vec3& wo, double u_select, double u1,
                                            double u2) const {
  if (!(wo.z > 0)) return std::nullopt;
  const auto& prob = st.prob;
  const auto& axis = st.axis;

  int chosen = 0;
  double acc = prob[0];
  for (int k = 0; k < lobe_count && u_select >= acc; ++k) {
    chosen = 1 + k;
    acc += prob[1 + k];
  }
  Vec3 wi;
  double phi = 2.0 * kPi * u2;
  if (chosen == 0) {
    // Cosine-weighted hemisphere (Malley): cos^2 theta = 1 - u.
    double sin_t = std::sqrt(u1);
    double cos_t = std::sqrt(1.0 - u1);
    wi = {sin_t * std::cos(phi), sin_t * std::sin(phi), cos_t};
  } else {
    // cos alpha = u^(1/(n+1)); sin^2 alpha via expm1 so that a sharp lobe (n ~ 1e4)
    // keeps its spread instead of rounding every sample onto the axis.
    double n = lobes[chosen - 1].n;
    double log_u = std::log1p(-u1);  // log of a uniform in (0, 1]: never log(0)
    double cos_a = std::exp(log_u / (n + 1.0));
    double sin_a = std::sqrt(std::max(0.0, -std::expm1(2.0 * log_u / (n + 1.0))));
    Frame f = Frame::from_normal(axis[chosen - 1]);
    wi = f.to_world({sin_a * std::cos(phi), sin_a * std::sin(phi), cos_a});
  }
  if (!(wi.z > 0)) return std::nullopt;
  double p = pdf(st, wi);
  if (!(p > 0) || !std::isfinite(p)) return std::nullopt;
  return BrdfSample{wi, eval(wi, wo), p};
}

void Lafortune::validate(const std::string& source) const {
  for (int c = 0; c < 3; ++c)
    if (!(rho_d[c] >= 0.0 && rho_d[c] <= 1.0))
      throw Error(source, "diffuse albedo rho_d[" + std::to_string(c) + "] = " +
                              fmt(rho_d[c]) + " is outside [0, 1]");
  if (lobe_count < 0 || lobe_count > kMaxLobes)
    throw Error(source, "lobe count " + std::to_string(lobe_count) + " is outside [0, " +
                            std::to_string(kMaxLobes) + "]");
  for (int k = 0; k < lobe_count; ++k) {
    const LafortuneLobe& l = lobes[k];
    std::string where = "lobe " + std::to_string(k) + ": ";
    if (!std::isfinite(l.cx) || !std::isfinite(l.cy) || !std::isfinite(l.cz))
      throw Error(source, where + "C is not finite");
    if (!(l.n >= 0.5 && l.n <= 1e5))
      throw Error(source, where + "exponent n = " + fmt(l.n) + " is outside [0.5, 1e5]");
    const double cmax = std::max({std::abs(l.cx), std::abs(l.cy), l.cz});
    if (cmax > 0 && l.n * std::log(cmax) >= kLogCap)
      throw Error(source, where + "peak max(|Cx|, |Cy|, Cz)^n = exp(" + fmt(l.n * std::log(cmax)) +
                              ") reaches the model's cap exp(" + fmt(kLogCap) + "); reduce |C| or n");
  }
}

}  // namespace cider
