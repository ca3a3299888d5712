// The fitter's model and objective: eq. 7 against a direct computation, the analytic
// Jacobian against finite differences, and no NaN/Inf anywhere inside the bounds.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

#include "cider/error.h"
#include "cider/fit/model.h"
#include "cider/fit/synthetic.h"

using namespace cider;
using namespace cider::fit;

namespace {

TexelData figurine_texel(const Params& truth, double noise = 0) {
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  return synthesize(truth, dirs, noise, 3, 1);
}

std::vector<double> random_point(const ModelSpec& m, const Bounds& b, std::mt19937_64& g) {
  std::vector<double> lo, hi, x(m.dim());
  b.lower_upper(m, lo, hi);
  std::uniform_real_distribution<double> U(0, 1);
  for (int i = 0; i < m.dim(); ++i) x[i] = lo[i] + U(g) * (hi[i] - lo[i]);
  return x;
}

}  // namespace

TEST(FitModel, RigLikeDirectionsLookLikeTheRig) {
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  EXPECT_GT(dirs.size(), 150u);  // "a few hundred samples"
  EXPECT_LT(dirs.size(), 1056u);
  for (const auto& d : dirs) {
    EXPECT_NEAR(d[0] * d[0] + d[1] * d[1] + d[2] * d[2], 1.0, 1e-12);
    EXPECT_GE(d[2], 0.1);
    EXPECT_GE(d[5], 0.1);
  }
}

TEST(FitModel, ObjectiveIsEquationSeven) {
  Params truth = ceramic_truth(0.3);
  TexelData t = figurine_texel(truth);
  std::mt19937_64 g(1);
  for (bool normals : {false, true}) {
    ModelSpec m{.lobes = 2, .normals = normals};
    Objective obj(t, m);
    for (int trial = 0; trial < 20; ++trial) {
      auto x = random_point(m, Bounds{}, g);
      Params p = unpack(m, x.data());
      double e = 0;
      for (size_t j = 0; j < t.size(); ++j) {
        double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
        auto f = eval_brdf(p, wi, wo);
        // With a co-estimated normal n' the samples, divided by the irradiance at the given
        // normal (z), are predicted as f times cos(n', wi) / cos(z, wi).
        const auto n = p.normal_local();
        const double ratio = normals ? (n[0] * wi[0] + n[1] * wi[1] + n[2] * wi[2]) / wi[2] : 1.0;
        e += std::pow(t.r[j] - ratio * f[0], 2) + std::pow(t.g[j] - ratio * f[1], 2) + std::pow(t.b[j] - ratio * f[2], 2);
      }
      EXPECT_NEAR(obj.value(x.data()), e, 1e-9 * e) << "normals " << normals;
    }
    // At the truth (normal offset 0) the objective is zero.
    std::vector<double> xt(m.dim(), 0.0);
    pack(m, truth, xt.data());
    EXPECT_LT(obj.value(xt.data()), 1e-20);
  }
}

TEST(FitModel, ProjectedDiffuseIsTheLeastSquaresRho) {
  for (bool normals : {false, true}) {
  Params truth = ceramic_truth(0.6);
  if (normals) {  // a tilted normal: the irradiance ratio weights the projection
    truth.normal_a = 0.08;
    truth.normal_b = 0.05;
  }
  TexelData t = figurine_texel(truth);
  ModelSpec full{.lobes = 2, .normals = normals}, proj{.lobes = 2, .normals = normals, .project_diffuse = true};
  std::vector<double> xf(full.dim()), xp(proj.dim());
  pack(full, truth, xf.data());
  pack(proj, truth, xp.data());
  double rho[3];
  EXPECT_LT(Objective(t, proj).value(xp.data(), rho), 1e-20);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(rho[c], truth.rho[c], 1e-12);
  // With wrong lobes the projected objective is the minimum over rho of the full one.
  xp[2] *= 0.9;
  std::copy(xp.begin(), xp.end(), xf.begin() + 3);
  double e_proj = Objective(t, proj).value(xp.data(), rho);
  for (int c = 0; c < 3; ++c) xf[c] = rho[c];
  Objective of(t, full);
  double e_at = of.value(xf.data());
  EXPECT_NEAR(e_proj, e_at, 1e-12 * e_at);
  for (int c = 0; c < 3; ++c) {
    for (double d : {-1e-3, 1e-3}) {
      std::vector<double> x2 = xf;
      x2[c] += d;
      EXPECT_GT(of.value(x2.data()), e_at);
    }
  }
  }
}

TEST(FitModel, JacobianMatchesFiniteDifferences) {
  Params truth = ceramic_truth(0.4);
  TexelData t = figurine_texel(truth, 0.02);
  std::mt19937_64 g(7);
  for (int lobes : {1, 2})
  for (bool normals : {false, true}) {
    ModelSpec m{.lobes = lobes, .normals = normals};
    Objective obj(t, m);
    const int D = m.dim(), M = 3 * int(t.size());
    for (int trial = 0; trial < 5; ++trial) {
      // Points near the truth, where lobes are active on many samples; with normals, a
      // tilted normal (the frame derivatives are not trivial at a = b = 0 only).
      std::vector<double> x(D);
      Params at = truth;
      if (normals) {
        at.normal_a = 0.06;
        at.normal_b = -0.04;
      }
      pack(m, at, x.data());
      std::normal_distribution<double> N(0, 0.02);
      for (double& v : x) v += N(g);
      std::vector<double> r(M), J(size_t(M) * D), rp(M), rm(M);
      obj.residuals(x.data(), r.data(), J.data());
      double worst = 0;
      for (int col = 0; col < D; ++col) {
        std::vector<double> xp = x, xm = x;
        double h = 1e-6 * std::max(1.0, std::abs(x[col]));
        xp[col] += h;
        xm[col] -= h;
        obj.residuals(xp.data(), rp.data());
        obj.residuals(xm.data(), rm.data());
        double scale = 0;
        for (int i = 0; i < M; ++i) scale = std::max(scale, std::abs(J[size_t(col) * M + i]));
        for (int i = 0; i < M; ++i) {
          double fd = (rp[i] - rm[i]) / (2 * h);
          // Relative to the column's scale, above the difference quotient's own rounding
          // floor (a few ulps of the residual over 2h): a nearly inactive lobe column holds
          // values near that floor.
          double floor = 8 * std::numeric_limits<double>::epsilon() * std::max(1.0, std::abs(r[i])) / (2 * h);
          double e = std::max(0.0, std::abs(fd - J[size_t(col) * M + i]) - floor) / std::max(scale, 1e-8);
          worst = std::max(worst, e);
        }
      }
      EXPECT_LT(worst, 1e-5) << "lobes " << lobes << " normals " << normals;
    }
  }
}

TEST(FitModel, FiniteEverywhereInsideTheBounds) {
  // Grazing directions (cos ~ 1e-3), mirror configurations, and the corners of the box
  // (n = 1e4, |C| = 1.5) must give finite objective values and residuals.
  TexelData t;
  std::mt19937_64 g(5);
  std::uniform_real_distribution<double> U(0, 1);
  for (int j = 0; j < 200; ++j) {
    double ct = j % 4 == 0 ? 1e-3 : U(g), st = std::sqrt(1 - ct * ct), ph = 6.283 * U(g);
    double wo[3] = {st * std::cos(ph), st * std::sin(ph), ct};
    double wi[3] = {-wo[0], -wo[1], wo[2]};
    if (j % 3 == 0) {
      double c2 = U(g);
      wi[0] = std::sqrt(1 - c2 * c2);
      wi[1] = 0;
      wi[2] = c2;
    }
    double rgb[3] = {0.1, 0.2, 1e3};
    t.add(wi, wo, rgb);
  }
  for (bool normals : {false, true}) {
    ModelSpec m{.lobes = 2, .normals = normals};
    Bounds b;
    std::vector<double> lo, hi;
    b.lower_upper(m, lo, hi);
    Objective obj(t, m);
    std::vector<double> r(3 * t.size()), J(3 * t.size() * m.dim());
    for (int trial = 0; trial < 300; ++trial) {
      std::vector<double> x(m.dim());
      for (int i = 0; i < m.dim(); ++i) {
        double u = U(g);
        x[i] = trial % 3 == 0 ? (u < 0.5 ? lo[i] : hi[i]) : lo[i] + u * (hi[i] - lo[i]);
      }
      double e = obj.value(x.data());
      ASSERT_TRUE(std::isfinite(e)) << "trial " << trial;
      obj.residuals(x.data(), r.data(), J.data());
      for (double v : r) ASSERT_TRUE(std::isfinite(v));
      for (double v : J) ASSERT_TRUE(std::isfinite(v));
    }
  }
}

TEST(FitModel, BrdfErrorIsZeroForEqualAndGrowsWithDifference) {
  Params a = ceramic_truth(0.2), b = a;
  EXPECT_EQ(brdf_error(a, b).rms, 0.0);
  b.rho[1] += 0.01;
  double e1 = brdf_error(b, a).relative;
  b.rho[1] += 0.04;
  EXPECT_GT(brdf_error(b, a).relative, e1);
  EXPECT_GT(e1, 0.0);
  // Swapping the two lobes is the same BRDF.
  Params s = a;
  std::swap(s.lobe[0], s.lobe[1]);
  EXPECT_LT(brdf_error(s, a).relative, 1e-14);
}

TEST(FitModel, NaNInSamplesIsRejected) {
  TexelData t = figurine_texel(ceramic_truth(0.5));
  t.g[7] = std::nan("");
  t.id = 42;
  try {
    t.validate("samples.bin");
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("texel 42 sample 7"), std::string::npos) << e.what();
  }
  TexelData u = figurine_texel(ceramic_truth(0.5));
  u.wix[3] *= 2;
  EXPECT_THROW(u.validate("samples.bin"), Error);
}
