// The fitter's model and objective: eq. 7 against a direct computation, the analytic
// Jacobian against finite differences, and no NaN/Inf anywhere inside the bounds.
#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cstring>
#include <cmath>
#include <cstdio>
#include <limits>
#include <random>

#include "cider/error.h"
#include "cider/fit/fast_math.h"
#include "cider/fit/model.h"
#include "cider/fit/synthetic.h"
#include "cider/isa.h"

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
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(rho[c], truth.rho_d[c], 1e-12);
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
  b.rho_d[1] += 0.01;
  double e1 = brdf_error(b, a).relative;
  b.rho_d[1] += 0.04;
  EXPECT_GT(brdf_error(b, a).relative, e1);
  EXPECT_GT(e1, 0.0);
  // Swapping the two lobes is the same BRDF.
  Params s = a;
  std::swap(s.lobes[0], s.lobes[1]);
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

// The single-precision log2 of the float objective, against std::log2 in double: every
// mantissa at the exponents where the reduction changes (x in [1/2, 2)), a stride elsewhere.
TEST(FastMath, Log2WithinItsBoundOnEveryMantissa) {
  std::vector<float> x(1 << 23), y(x.size());
  double worst = 0;
  for (int e : {-126, -60, -2, -1, 0, 1, 2, 30}) {
    const int stride = (e == -1 || e == 0) ? 1 : 13;
    size_t n = 0;
    for (uint32_t m = 0; m < (1u << 23); m += stride) x[n++] = std::ldexp(1.0f + float(m) * 0x1p-23f, e);
    fast_log2(n, x.data(), y.data());
    for (size_t i = 0; i < n; ++i) {
      const double truth = std::log2(double(x[i]));
      const double err = std::abs(double(y[i]) - truth) / std::max(1.0, std::abs(truth));
      worst = std::max(worst, err);
      ASSERT_LE(err, kLog2AbsError) << "x = " << x[i];
    }
  }
  std::printf("fast_log2: worst |error| / max(1, |log2 x|) = %.3g (bound %.3g)\n", worst, kLog2AbsError);
}

TEST(FastMath, Exp2WithinItsBoundOverItsRange) {
  // Every 31st float in [-1/2, 1/2] with |y| >= 2^-20 (the polynomial's interval), and a dense
  // grid over [-126, 126] (every integer part).
  std::vector<float> y, out;
  for (uint32_t bits = std::bit_cast<uint32_t>(0x1p-20f); bits <= std::bit_cast<uint32_t>(0.5f); bits += 31) {
    y.push_back(std::bit_cast<float>(bits));
    y.push_back(-std::bit_cast<float>(bits));
  }
  for (int i = 0; i <= 4000000; ++i) y.push_back(float(-126.0 + 252.0 * i / 4000000));
  out.resize(y.size());
  fast_exp2(y.size(), y.data(), out.data());
  double worst = 0;
  for (size_t i = 0; i < y.size(); ++i) {
    const double truth = std::exp2(double(y[i]));
    const double err = std::abs(double(out[i]) - truth) / truth;
    worst = std::max(worst, err);
    ASSERT_LE(err, kExp2RelError) << "y = " << y[i];
  }
  std::printf("fast_exp2: worst relative error = %.3g (bound %.3g)\n", worst, kExp2RelError);
}

// The float objective (DE's selection) against the double one at random points inside the
// bounds, for every model form, texel sizes that are not multiples of the 16-float padding.
TEST(FitModel, SinglePrecisionObjectiveMatchesDouble) {
  std::mt19937_64 g(11);
  double worst_moderate = 0, worst_any = 0, worst_near = 0;
  for (double noise : {0.0, 0.02}) {
    Params truth = ceramic_truth(0.4);
    TexelData t = figurine_texel(truth, noise);
    ASSERT_NE(t.size() % 16, 0u);
    for (int lobes : {1, 2})
      for (bool normals : {false, true})
        for (bool project : {false, true}) {
          ModelSpec m{.lobes = lobes, .normals = normals, .project_diffuse = project};
          Objective obj(t, m);
          for (int trial = 0; trial < 200; ++trial) {
            auto x = random_point(m, Bounds{}, g);
            const double e64 = obj.value(x.data()), e32 = obj.value_f32(x.data());
            const double rel = std::abs(e32 - e64) / e64;
            double max_n = 0;
            for (int k = 0; k < lobes; ++k) max_n = std::max(max_n, std::exp(x[m.lobe_offset(k) + 3]));
            worst_any = std::max(worst_any, rel);
            // The lobe's relative error grows with n (n times log2's input rounding, 2^-24),
            // E's is about twice the lobe's where the lobe dominates the residuals.
            if (max_n <= 300) worst_moderate = std::max(worst_moderate, rel);
            EXPECT_LE(rel, max_n <= 300 ? 1e-4 : 3e-3) << "lobes " << lobes << " normals " << normals << " n " << max_n;
          }
          // Near the optimum (every parameter within 2% of the truth; sharp lobe n = 300), where
          // DE's last generations select: the float rounding of the lobe's base (~3 2^-24) times
          // n log2 gives the lobe ~6e-5 relative error, E within 1e-4, rho within 1e-6.
          Params near = truth;
          near.lobe_count = lobes;
          if (normals) near.normal_a = 0.01;
          std::uniform_real_distribution<double> jitter(0.98, 1.02);
          for (int trial = 0; trial < 50; ++trial) {
            std::vector<double> x(m.dim());
            pack(m, near, x.data());
            for (double& v : x) v *= jitter(g);
            double rho64[3] = {0, 0, 0}, rho32[3] = {0, 0, 0};
            const double e64 = obj.value(x.data(), rho64), e32 = obj.value_f32(x.data(), rho32);
            EXPECT_LE(std::abs(e32 - e64), 1e-4 * e64) << "lobes " << lobes << " normals " << normals;
            worst_near = std::max(worst_near, std::abs(e32 - e64) / e64);
            for (int c = 0; c < 3; ++c) EXPECT_NEAR(rho32[c], rho64[c], 1e-6);
          }
          // At the truth without noise both are ~0 (float: at its rounding floor).
          if (noise == 0 && lobes == 2) {
            std::vector<double> xt(m.dim());
            pack(m, truth, xt.data());
            double sum_sq = 0;
            for (size_t j = 0; j < t.size(); ++j) sum_sq += t.r[j] * t.r[j] + t.g[j] * t.g[j] + t.b[j] * t.b[j];
            EXPECT_LT(obj.value_f32(xt.data()), 1e-10 * sum_sq);
          }
        }
  }
  std::printf("float objective: worst relative error %.3g (random points, n <= 300), %.3g (any n), %.3g (near the optimum)\n",
              worst_moderate, worst_any, worst_near);
}

// Every kernel level this build has and this CPU runs (cider/isa.h) computes the same
// objective, residuals and Jacobian, bit for bit: the float objective with a fixed 16-lane
// summation order and its fused operations written out (objective_f32.cpp), the double kernels
// with SLEEF's deterministic exp / log, no contraction and a fixed 8-way summation order
// (objective_kernels.cpp).
TEST(KernelLevels, EveryRunnableLevelComputesTheSameObjective) {
  const std::vector<Isa> levels = runnable_isas();
  const Isa chosen = kernel_isa();
  std::string names;
  for (Isa i : levels) names += std::string(names.empty() ? "" : ", ") + to_string(i);
  RecordProperty("levels", names);
  if (levels.size() < 2) GTEST_SKIP() << "one kernel level only (" << names << "): nothing to compare";
  std::printf("kernel levels compared: %s\n", names.c_str());
  std::mt19937_64 g(5);
  const TexelData t = figurine_texel(ceramic_truth(0.4), 0.02);
  for (int lobes : {1, 2})
    for (bool normals : {false, true}) {
      ModelSpec m{.lobes = lobes, .normals = normals};
      Objective obj(t, m);
      const size_t nr = 3 * t.size(), np = size_t(m.dim());
      for (int trial = 0; trial < 20; ++trial) {
        const auto x = random_point(m, Bounds{}, g);
        double e64_0 = 0, e32_0 = 0;
        std::vector<double> r0(nr), j0(nr * np);
        for (size_t li = 0; li < levels.size(); ++li) {
          set_kernel_isa(levels[li]);
          std::vector<double> r(nr), jac(nr * np);
          const double e64 = obj.value(x.data()), e32 = obj.value_f32(x.data());
          obj.residuals(x.data(), r.data(), jac.data());
          if (li == 0) {
            e64_0 = e64, e32_0 = e32, r0 = r, j0 = jac;
            continue;
          }
          EXPECT_EQ(std::bit_cast<uint64_t>(e64), std::bit_cast<uint64_t>(e64_0))
              << to_string(levels[li]) << " lobes " << lobes << " normals " << normals << ": " << e64 << " vs " << e64_0;
          // Bit for bit: the float objective's sums and fused operations are the same on every level.
          EXPECT_EQ(std::bit_cast<uint64_t>(e32), std::bit_cast<uint64_t>(e32_0))
              << to_string(levels[li]) << " lobes " << lobes << " normals " << normals << ": " << e32 << " vs " << e32_0;
          EXPECT_EQ(std::memcmp(r.data(), r0.data(), nr * sizeof(double)), 0) << to_string(levels[li]) << ": residuals differ";
          EXPECT_EQ(std::memcmp(jac.data(), j0.data(), nr * np * sizeof(double)), 0) << to_string(levels[li]) << ": Jacobians differ";
        }
      }
    }
  set_kernel_isa(chosen);
}

// A level that is not one, or that this build or CPU lacks, is an error naming it.
TEST(KernelLevels, AnUnknownOrUnavailableLevelIsAClearError) {
  try {
    parse_isa("avx9", "CIDER_ISA=avx9");
    ADD_FAILURE() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("CIDER_ISA=avx9: unknown instruction-set level"), std::string::npos) << e.what();
  }
  const Isa chosen = kernel_isa();
  for (Isa i : {Isa::X86_64, Isa::X86_64_V3, Isa::X86_64_V4, Isa::Native}) {
    bool runnable = false;
    for (Isa r : runnable_isas()) runnable = runnable || r == i;
    if (runnable) {
      EXPECT_NO_THROW(set_kernel_isa(i));
    } else {
      EXPECT_THROW(set_kernel_isa(i), Error) << to_string(i);
    }
  }
  set_kernel_isa(chosen);
  EXPECT_EQ(kernel_isa(), chosen);
}
