#pragma once
// Lambert + K Lafortune lobes (Lafortune et al. 1997), the glazed-ceramic family. This is
// the one definition of the family: the renderer shades with it, the fitter's parameters
// are it (fit::Params) and its vectorised kernels are tested against it, and the
// evaluation's texel maps hold it.
//
//   f_r(wi, wo) = rho_d / pi + sum_k max(0, Cx_k wi.x wo.x + Cy_k wi.y wo.y + Cz_k wi.z wo.z)^n_k
//
// Directions are unit vectors in the local shading frame (z = normal), both pointing
// away from the surface. rho_d is the diffuse albedo per RGB channel (so the diffuse term
// is rho_d / pi); the lobes are grey (shared by the channels). A lobe whose base is <= 0
// contributes exactly 0 (pbrt-v1's clamp): otherwise non-integer n gives NaN and even n a
// false mirrored lobe. Powers are taken in log space, n ln base capped at kLogCap (a value
// of e^30 ~ 1e13, far above any physical BRDF), so that no lobe overflows: a scene's
// material never reaches the cap (validate), a fitted lobe may, and the renderer then shows
// what the fitter's objective saw. The whole model is evaluated in double precision.
#include <algorithm>
#include <array>
#include <cmath>
#include <optional>
#include <string>

#include "cider/brdf_sample.h"
#include "cider/frame.h"

namespace cider {

struct LafortuneLobe {
  double cx = 0, cy = 0, cz = 0, n = 1;
};


class Lafortune {
 public:
  // Up to 8 lobes in a BRDF: a blend of four 2-lobe texels (eval/texel_map.h) holds all
  // their lobes; a scene file's material or a fitted texel holds at most kMaxModelLobes.
  static constexpr int kMaxLobes = 8;
  static constexpr int kMaxModelLobes = 3;
  static constexpr double kLogCap = 30.0;
  static constexpr double kCapValue = 10686474581524.463;  // e^kLogCap (tested)

  Vec3 rho_d{0.0};
  int lobe_count = 0;
  std::array<LafortuneLobe, kMaxLobes> lobes{};

  // For a fixed outgoing direction every lobe's base is a dot product with wi:
  // base_k = s_k . wi, s_k = (Cx wo.x, Cy wo.y, Cz wo.z). A renderer that evaluates one
  // vertex under many lamps computes the s_k once (axes) and then evaluates cheaply.
  // Bases below min_base = max(0, 1 - 50/n) contribute less than exp(-kNegligibleLog) ~ 2e-22
  // and are skipped without a log/exp (most lamp directions are far outside a sharp lobe).
  static constexpr double kNegligibleLog = 50.0;
  struct LobeAxes {
    std::array<Vec3, kMaxLobes> s{};
    std::array<double, kMaxLobes> min_base{};
  };
  LobeAxes axes(const Vec3& wo) const;
  Vec3 eval(const Vec3& wi, const Vec3& wo, const LobeAxes& axes) const;

  // min(max(0, base)^n, e^kLogCap): every lobe's value is this (pow overflows to inf, which
  // the cap takes; the vectorised kernels compute it as exp(min(n ln base, kLogCap))).
  static double lobe_power(double base, double n) { return base > 0 ? std::min(std::pow(base, n), kCapValue) : 0.0; }
  // One lobe's value at a direction pair.
  static double lobe_value(const LafortuneLobe& l, const Vec3& wi, const Vec3& wo) {
    return lobe_power(l.cx * wi.x * wo.x + l.cy * wi.y * wo.y + l.cz * wi.z * wo.z, l.n);
  }
  // A lobe's largest value over direction pairs above the horizon: max(|Cx|, |Cy|, Cz+)^n,
  // capped (a negative Cz only lowers the base when both z > 0).
  static double lobe_peak(const LafortuneLobe& l) {
    return lobe_power(std::max({std::abs(l.cx), std::abs(l.cy), l.cz}), l.n);
  }
  // f_r per channel; 0 when either direction is below the horizon.
  Vec3 eval(const Vec3& wi, const Vec3& wo) const { return eval(wi, wo, axes(wo)); }

  // Importance sampling: a mixture of cosine-weighted hemisphere sampling (chosen with
  // probability proportional to the mean diffuse albedo) and, per lobe, a cos^n lobe
  // around the lobe's peak direction s = (Cx wo.x, Cy wo.y, Cz wo.z)/|.| (chosen in
  // proportion to an albedo estimate |s|^n 2 pi / (n + 2)). The density is defined on the
  // whole sphere; a draw that lands below the horizon returns nullopt, so the density
  // integrates over the upper hemisphere to 1 minus the probability of such a miss.
  std::optional<BrdfSample> sample(const Vec3& wo, double u_select, double u1, double u2) const {
    return sample(strategy(wo), wo, u_select, u1, u2);
  }
  double pdf(const Vec3& wo, const Vec3& wi) const { return pdf(strategy(wo), wi); }

  // The sampling strategy depends on wo only: selection probabilities ([0] diffuse, [1 + k]
  // lobe k) and each lobe's unit peak axis. A renderer shading one vertex under many lamps
  // computes it once per vertex.
  struct Strategy {
    std::array<double, kMaxLobes + 1> prob{};
    std::array<Vec3, kMaxLobes> axis{};
  };
  Strategy strategy(const Vec3& wo) const;
  std::optional<BrdfSample> sample(const Strategy& st, const Vec3& wo, double u_select, double u1, double u2) const;
  double pdf(const Strategy& st, const Vec3& wi) const;

  // Throws cider::Error(source, ...) if a parameter is out of its physical/numeric range
  // (negative or >1 albedo, n outside [0.5, 1e5], a lobe whose peak reaches the cap).
  void validate(const std::string& source) const;
};

}  // namespace cider
