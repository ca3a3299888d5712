#include "cider/hdr.h"

#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>

#include <algorithm>
#include <cmath>
#include <limits>

#include "cider/error.h"

namespace cider {
namespace {
double hat(int z, int zmax) { return double(std::min(z, zmax - z)) + 1.0; }
}  // namespace

RecoveredResponse recover_response(const std::vector<std::vector<uint16_t>>& codes, const std::vector<double>& times,
                                   int bits, double lambda) {
  if (codes.size() != times.size() || codes.size() < 2) throw Error("response", "one code list per exposure, at least 2");
  const size_t n = codes[0].size();
  for (const auto& c : codes)
    if (c.size() != n) throw Error("response", "every exposure needs the same pixels");
  if (n == 0) throw Error("response", "no pixels to recover the response from");
  const int levels = 1 << bits, zmax = levels - 1;
  // g on K knots (every code for 8 bits; 256 knots, linearly interpolated, for 12 bits, so
  // that each knot sees as many observations at any bit depth).
  const int K = std::min(levels, 256);
  const double per_knot = double(K - 1) / zmax;
  // Unknowns: g at the knots, then ln E_i.
  const int unknowns = K + int(n);
  std::vector<Eigen::Triplet<double>> t;
  std::vector<double> rhs;
  int row = 0;
  for (size_t j = 0; j < codes.size(); ++j) {
    const double lt = std::log(times[j]);
    for (size_t i = 0; i < n; ++i) {
      const int z = codes[j][i];
      if (z > zmax) throw Error("response", "code " + std::to_string(z) + " exceeds " + std::to_string(bits) + " bits");
      // Clipped codes (0 and z_max) only bound the exposure: no equation.
      if (z == 0 || z == zmax) continue;
      const double w = hat(z, zmax) / (zmax / 255.0);
      const double u = z * per_knot;
      const int k0 = std::min(K - 2, int(u));
      const double f = u - k0;
      t.emplace_back(row, k0, w * (1 - f));
      t.emplace_back(row, k0 + 1, w * f);
      t.emplace_back(row, K + int(i), -w);
      rhs.push_back(w * lt);
      ++row;
    }
  }
  t.emplace_back(row, K / 2, 1.0);  // g(knot_mid) = 0: the free scale
  rhs.push_back(0.0);
  ++row;
  for (int k = 1; k < K - 1; ++k) {
    const double w = lambda * hat(k, K - 1);
    t.emplace_back(row, k - 1, w);
    t.emplace_back(row, k, -2 * w);
    t.emplace_back(row, k + 1, w);
    rhs.push_back(0.0);
    ++row;
  }
  Eigen::SparseMatrix<double> A(row, unknowns);
  A.setFromTriplets(t.begin(), t.end());
  Eigen::VectorXd b = Eigen::Map<Eigen::VectorXd>(rhs.data(), Eigen::Index(rhs.size()));
  Eigen::SparseMatrix<double> AtA = A.transpose() * A;
  Eigen::VectorXd Atb = A.transpose() * b;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> solver(AtA);
  if (solver.info() != Eigen::Success) throw Error("response", "the least-squares system is singular");
  Eigen::VectorXd x = solver.solve(Atb);
  if (solver.info() != Eigen::Success || !x.allFinite()) throw Error("response", "solving for the response failed");
  RecoveredResponse r;
  r.bits = bits;
  r.g.resize(size_t(levels));
  for (int z = 0; z < levels; ++z) {
    const double u = z * per_knot;
    const int k0 = std::min(K - 2, int(u));
    const double f = u - k0;
    r.g[size_t(z)] = (1 - f) * x[k0] + f * x[k0 + 1];
  }
  // Monotone by construction of the data, but the extrapolated ends (codes never seen)
  // may bend: enforce a non-decreasing curve so that merging never inverts an order.
  for (int z = 1; z < levels; ++z) r.g[size_t(z)] = std::max(r.g[size_t(z)], r.g[size_t(z - 1)]);
  return r;
}

MergedImage merge_brackets(const std::vector<std::vector<uint16_t>>& brackets, const std::vector<double>& times,
                           const std::array<RecoveredResponse, 3>& responses, int width, int height) {
  const size_t np = size_t(width) * height * 3;
  if (brackets.size() != times.size() || brackets.empty()) throw Error("merge", "one bracket image per exposure");
  for (const auto& b : brackets)
    if (b.size() != np) throw Error("merge", "bracket images differ in size");
  MergedImage m;
  m.width = width;
  m.height = height;
  m.rgb.assign(np, 0.0f);
  std::vector<size_t> saturated;
  float largest = 0;
  for (size_t i = 0; i < np; ++i) {
    const RecoveredResponse& r = responses[i % 3];
    const int zmax = (1 << r.bits) - 1;
    double num = 0, den = 0;
    bool all_saturated = true;
    for (size_t j = 0; j < brackets.size(); ++j) {
      const int z = brackets[j][i];
      if (z < zmax) all_saturated = false;
      // The end codes carry no information about the exposure (clipped): weight 0.
      const double w = (z == 0 || z == zmax) ? 0.0 : hat(z, zmax);
      num += w * (r.g[size_t(z)] - std::log(times[j]));
      den += w;
    }
    if (den > 0) {
      m.rgb[i] = float(std::exp(num / den));
      largest = std::max(largest, m.rgb[i]);
    } else if (all_saturated) {
      saturated.push_back(i);
    }  // else: black in every exposure, 0
  }
  for (size_t i : saturated) m.rgb[i] = largest;
  m.saturated = saturated.size();
  return m;
}

Vec3 chart_gains(const std::vector<Vec3>& measured, const std::vector<Vec3>& expected) {
  if (measured.size() != expected.size() || measured.empty()) throw Error("white balance", "one measurement per patch");
  Vec3 g;
  for (int c = 0; c < 3; ++c) {
    double ml = 0, ll = 0;
    for (size_t p = 0; p < measured.size(); ++p) {
      ml += measured[p][c] * expected[p][c];
      ll += expected[p][c] * expected[p][c];
    }
    if (!(ll > 0)) throw Error("white balance", "the chart's expected radiance is zero");
    g[c] = ml / ll;
  }
  return g;
}

const std::vector<Vec3>& color_chart_reflectances() {
  // sRGB (D65) values of the ColorChecker Classic as commonly published (e.g. BabelColor's
  // averages), linearised with the sRGB transfer function: an RGB stand-in for the chart,
  // not its spectra.
  static const std::vector<Vec3> rho = [] {
    const int srgb[24][3] = {{115, 82, 68},   {194, 150, 130}, {98, 122, 157},  {87, 108, 67},   {133, 128, 177},
                             {103, 189, 170}, {214, 126, 44},  {80, 91, 166},   {193, 90, 99},   {94, 60, 108},
                             {157, 188, 64},  {224, 163, 46},  {56, 61, 150},   {70, 148, 73},   {175, 54, 60},
                             {231, 199, 31},  {187, 86, 149},  {8, 133, 161},   {243, 243, 242}, {200, 200, 200},
                             {160, 160, 160}, {122, 122, 121}, {85, 85, 85},    {52, 52, 52}};
    std::vector<Vec3> out;
    for (const auto& p : srgb) {
      Vec3 v;
      for (int c = 0; c < 3; ++c) {
        const double s = p[c] / 255.0;
        v[c] = s <= 0.04045 ? s / 12.92 : std::pow((s + 0.055) / 1.055, 2.4);
      }
      out.push_back(v);
    }
    return out;
  }();
  return rho;
}

}  // namespace cider
