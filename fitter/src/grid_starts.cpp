#include "cider/fit/grid_starts.h"

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>

namespace cider::fit {

std::vector<double> grid_exponents(const Bounds& b) {
  std::vector<double> out;
  for (double n = std::max(1.0, b.n_lo); n <= b.n_hi * (1 + 1e-12); n *= 2) out.push_back(n);
  return out;
}

std::vector<GridStart> phong_grid_starts(const TexelData& t, const ModelSpec& m, const Bounds& b, size_t keep) {
  const std::vector<double> ns = grid_exponents(b);
  const size_t K = ns.size(), N = t.size();
  // Moments over the samples, each weighted by w^2: W = sum w^2, G[i] = sum w^2 g_i,
  // GG[i][j] = sum w^2 g_i g_j, I[c] = sum w^2 I_c, H[i][c] = sum w^2 g_i I_c, II = sum w^2 |I|^2.
  std::vector<double> G(K, 0.0), GG(K * K, 0.0), H(K * 3, 0.0), g(K);
  double W = 0, I[3] = {0, 0, 0}, II = 0;
  for (size_t j = 0; j < N; ++j) {
    const double w2 = t.weight.empty() ? 1.0 : t.weight[j] * t.weight[j];
    const double mirror = -t.wix[j] * t.wox[j] - t.wiy[j] * t.woy[j] + t.wiz[j] * t.woz[j];
    // The exponents double from one to the next, so each power is the square of the one before.
    g[0] = mirror > 0 ? std::pow(mirror, ns[0]) : 0.0;
    for (size_t i = 1; i < K; ++i) g[i] = g[i - 1] * g[i - 1];
    const double obs[3] = {t.r[j], t.g[j], t.b[j]};
    W += w2;
    for (int c = 0; c < 3; ++c) {
      I[c] += w2 * obs[c];
      II += w2 * obs[c] * obs[c];
    }
    for (size_t i = 0; i < K; ++i) {
      if (g[i] == 0) continue;
      G[i] += w2 * g[i];
      for (int c = 0; c < 3; ++c) H[i * 3 + c] += w2 * g[i] * obs[c];
      for (size_t k = i; k < K; ++k) GG[i * K + k] += w2 * g[i] * g[k];
    }
  }
  for (size_t i = 0; i < K; ++i)
    for (size_t k = 0; k < i; ++k) GG[i * K + k] = GG[k * K + i];

  const int L = std::clamp(m.lobes, 1, 2);
  std::vector<GridStart> out;
  // The error sum w^2 |I - f|^2 of unknowns x = (rho_d/pi per channel, a_1 .. a_L) for the
  // lobes `idx`: II - 2 x.b + x' A x, exact also after x is clamped.
  auto score = [&](const std::array<size_t, 2>& idx) {  // lobe l's exponent: ns[idx[l]], l < L
    const int D = 3 + L;
    // Fixed 5 x 5 (no allocation per scored pair); with one lobe the fifth unknown is
    // decoupled (identity row, zero right-hand side) and solves to 0.
    Eigen::Matrix<double, 5, 5> A = Eigen::Matrix<double, 5, 5>::Zero();
    Eigen::Matrix<double, 5, 1> rhs = Eigen::Matrix<double, 5, 1>::Zero();
    if (L == 1) A(4, 4) = 1;
    for (int c = 0; c < 3; ++c) {
      A(c, c) = W;
      rhs(c) = I[c];
      for (int l = 0; l < L; ++l) A(c, 3 + l) = A(3 + l, c) = G[idx[size_t(l)]];
    }
    for (int l = 0; l < L; ++l) {
      for (int q = 0; q < L; ++q) A(3 + l, 3 + q) = 3 * GG[idx[size_t(l)] * K + idx[size_t(q)]];
      rhs(3 + l) = H[idx[size_t(l)] * 3] + H[idx[size_t(l)] * 3 + 1] + H[idx[size_t(l)] * 3 + 2];
    }
    // A lobe no sample sees (all g = 0) leaves its column zero: a tiny ridge keeps the solve
    // defined and its amplitude 0.
    for (int d = 0; d < D; ++d) A(d, d) += 1e-12 * (A(d, d) + 1e-300) + 1e-300;
    Eigen::Matrix<double, 5, 1> x = A.ldlt().solve(rhs);
    for (int c = 0; c < 3; ++c) x(c) = std::clamp(x(c), b.rho_lo / std::numbers::pi, b.rho_hi / std::numbers::pi);
    GridStart s;
    s.params.family = Family::Lafortune;
    s.params.lobe_count = L;
    s.params.rho_d = Vec3(x(0), x(1), x(2)) * std::numbers::pi;
    for (int l = 0; l < L; ++l) {
      const double n = ns[idx[size_t(l)]];
      // c = a^(1/n) within the box of C and, with the peak bound, a <= (n + 2) / (2 pi).
      double a = std::max(0.0, x(3 + l));
      if (m.peak_bound) a = std::min(a, (n + 2) / (2 * std::numbers::pi));
      double c = a > 0 ? std::min(std::pow(a, 1.0 / n), std::min(-b.c_lo, b.c_hi)) : 0.0;
      x(3 + l) = std::pow(c, n);
      s.params.lobes[l] = {-c, -c, c, n};
    }
    s.objective = std::max(0.0, II - 2 * x.dot(rhs) + x.dot(A * x));
    return s;
  };
  if (L == 1) {
    for (size_t i = 0; i < K; ++i) out.push_back(score({i, 0}));
  } else {
    for (size_t i = 0; i < K; ++i)
      for (size_t k = i + 1; k < K; ++k) out.push_back(score({i, k}));
  }
  auto by_objective = [](const GridStart& a, const GridStart& b) { return a.objective < b.objective; };
  std::stable_sort(out.begin(), out.end(), by_objective);
  if (out.size() > keep) out.resize(keep);
  return out;
}

}  // namespace cider::fit
