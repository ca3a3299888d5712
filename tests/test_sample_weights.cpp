// Sample weights (docs/fitting.md, "Sample weights"): the weighted objective against a direct
// computation for every kernel (double, float, Jacobian, projected rho_d, microfacet), the
// weights' normalisation and errors, and the point of it: on samples whose noise differs from
// sample to sample, with each sample's sigma known, the weighted fit recovers the truth better.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

#include "cider/error.h"
#include "cider/fit/model.h"
#include "cider/fit/sample_weights.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic.h"

using namespace cider;
using namespace cider::fit;

namespace {

const auto& directions() {
  static const auto d = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  return d;
}

// A noisy texel with arbitrary positive weights (not from sigmas: the kernels must honour any).
TexelData weighted_texel(const Params& truth, uint64_t seed) {
  TexelData t = synthesize(truth, directions(), 0.03, seed, 1);
  std::mt19937_64 g(seed);
  std::uniform_real_distribution<double> U(0.05, 3.0);
  for (size_t j = 0; j < t.size(); ++j) t.weight.push_back(U(g));
  return t;
}

// sum_j s_j^2 |I_j - f_j|^2 through predict_sample: independent of the kernels.
double direct_objective(const TexelData& t, const Params& p) {
  double e = 0;
  for (size_t j = 0; j < t.size(); ++j) {
    const double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
    const auto f = predict_sample(p, wi, wo);
    const double s2 = t.weight.empty() ? 1.0 : t.weight[j] * t.weight[j];
    e += s2 * (std::pow(t.r[j] - f[0], 2) + std::pow(t.g[j] - f[1], 2) + std::pow(t.b[j] - f[2], 2));
  }
  return e;
}

Params near_truth(const Params& truth, bool normals, std::mt19937_64& g) {
  Params p = truth;
  std::uniform_real_distribution<double> J(0.97, 1.03);
  for (int c = 0; c < 3; ++c) p.rho_d[c] *= J(g);
  for (int k = 0; k < p.lobe_count; ++k) {
    p.lobes[k].cx *= J(g);
    p.lobes[k].cz *= J(g);
    p.lobes[k].n *= J(g);
  }
  if (normals) {
    p.normal_a = 0.05;
    p.normal_b = -0.03;
  }
  return p;
}

// The relative RMS difference of two models' predictions at the texel's sample directions.
double observed_error(const TexelData& t, const Params& fitted, const Params& truth) {
  double se = 0, st = 0;
  for (size_t j = 0; j < t.size(); ++j) {
    const double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
    const auto a = predict_sample(fitted, wi, wo), b = predict_sample(truth, wi, wo);
    for (int c = 0; c < 3; ++c) {
      se += (a[c] - b[c]) * (a[c] - b[c]);
      st += b[c] * b[c];
    }
  }
  return std::sqrt(se / st);
}

}  // namespace

TEST(SampleWeights, ObjectiveIsTheWeightedSumOfSquares) {
  const Params truth = ceramic_truth(0.4);
  const TexelData t = weighted_texel(truth, 5);
  std::mt19937_64 g(3);
  for (int lobes : {1, 2})
    for (bool normals : {false, true}) {
      ModelSpec m{.lobes = lobes, .normals = normals};
      const Objective obj(t, m);
      for (int trial = 0; trial < 5; ++trial) {
        Params p = near_truth(truth, normals, g);
        p.lobe_count = lobes;
        std::vector<double> x(size_t(m.dim()));
        pack(m, p, x.data());
        const double e = direct_objective(t, unpack(m, x.data()));
        EXPECT_NEAR(obj.value(x.data()), e, 1e-10 * e) << "lobes " << lobes << " normals " << normals;
        EXPECT_NEAR(obj.value_f32(x.data()), e, 2e-4 * e) << "float, lobes " << lobes << " normals " << normals;
        std::vector<double> r(3 * t.size());
        obj.residuals(x.data(), r.data());
        double rr = 0;
        for (double v : r) rr += v * v;
        EXPECT_NEAR(rr, e, 1e-10 * e);
      }
    }
  // Weights of 1 are no weights.
  TexelData ones = t;
  ones.weight.assign(t.size(), 1.0);
  TexelData none = t;
  none.weight.clear();
  ModelSpec m{.lobes = 2, .normals = true};
  std::vector<double> x(size_t(m.dim()));
  Params p = truth;
  p.normal_a = 0.02;
  pack(m, p, x.data());
  EXPECT_NEAR(Objective(ones, m).value(x.data()), Objective(none, m).value(x.data()), 1e-12 * Objective(none, m).value(x.data()));
}

// The projected rho_d is the weighted least-squares one: the full weighted objective at it is
// the projected value, and moving any channel's rho_d raises it.
TEST(SampleWeights, ProjectedDiffuseIsTheWeightedLeastSquaresRho) {
  const Params truth = ceramic_truth(0.6);
  const TexelData t = weighted_texel(truth, 9);
  std::mt19937_64 g(4);
  for (bool normals : {false, true}) {
    ModelSpec full{.lobes = 2, .normals = normals}, proj{.lobes = 2, .normals = normals, .project_diffuse = true};
    const Params p = near_truth(truth, normals, g);
    std::vector<double> xf(size_t(full.dim())), xp(size_t(proj.dim()));
    pack(full, p, xf.data());
    pack(proj, p, xp.data());
    double rho[3];
    const double e_proj = Objective(t, proj).value(xp.data(), rho);
    double rho32[3];
    Objective(t, proj).value_f32(xp.data(), rho32);
    for (int c = 0; c < 3; ++c) {
      xf[size_t(c)] = rho[c];
      EXPECT_NEAR(rho32[c], rho[c], 1e-5) << "float projection, normals " << normals;
    }
    const Objective of(t, full);
    const double e_at = of.value(xf.data());
    EXPECT_NEAR(e_proj, e_at, 1e-12 * e_at);
    for (int c = 0; c < 3; ++c)
      for (double d : {-1e-3, 1e-3}) {
        std::vector<double> x2 = xf;
        x2[size_t(c)] += d;
        EXPECT_GT(of.value(x2.data()), e_at) << "channel " << c << " normals " << normals;
      }
  }
}

TEST(SampleWeights, JacobianMatchesFiniteDifferences) {
  const Params truth = ceramic_truth(0.4);
  const TexelData t = weighted_texel(truth, 13);
  std::mt19937_64 g(8);
  for (int lobes : {1, 2})
    for (bool normals : {false, true}) {
      ModelSpec m{.lobes = lobes, .normals = normals};
      const Objective obj(t, m);
      Params p = near_truth(truth, normals, g);
      p.lobe_count = lobes;
      std::vector<double> x(size_t(m.dim()));
      pack(m, p, x.data());
      const int D = m.dim(), M = 3 * int(t.size());
      std::vector<double> r(3 * t.size()), J(3 * t.size() * size_t(D)), rp(3 * t.size()), rm(3 * t.size());
      obj.residuals(x.data(), r.data(), J.data());
      double worst = 0;
      for (int col = 0; col < D; ++col) {
        std::vector<double> xp = x, xm = x;
        const double h = 1e-6 * std::max(1.0, std::abs(x[size_t(col)]));
        xp[size_t(col)] += h;
        xm[size_t(col)] -= h;
        obj.residuals(xp.data(), rp.data());
        obj.residuals(xm.data(), rm.data());
        double scale = 0;
        for (int i = 0; i < M; ++i) scale = std::max(scale, std::abs(J[size_t(col) * M + i]));
        for (int i = 0; i < M; ++i) {
          const double fd = (rp[size_t(i)] - rm[size_t(i)]) / (2 * h);
          const double floor = 8 * std::numeric_limits<double>::epsilon() * std::max(1.0, std::abs(r[size_t(i)])) / (2 * h);
          worst = std::max(worst, std::max(0.0, std::abs(fd - J[size_t(col) * M + i]) - floor) / std::max(scale, 1e-8));
        }
      }
      EXPECT_LT(worst, 1e-5) << "lobes " << lobes << " normals " << normals;
    }
}

TEST(SampleWeights, MicrofacetObjectiveIsWeightedToo) {
  Params truth;
  truth.family = Family::Microfacet;
  truth.rho_d = Vec3(0.4, 0.3, 0.2);
  truth.f0 = Vec3(0.04);
  truth.alpha = 0.2;
  const TexelData t = weighted_texel(truth, 21);
  for (bool normals : {false, true}) {
    ModelSpec m{.family = Family::Microfacet, .lobes = 1, .normals = normals};
    const Objective obj(t, m);
    Params p = truth;
    p.alpha = 0.25;
    p.rho_d = Vec3(0.38, 0.31, 0.22);
    if (normals) p.normal_a = 0.04;
    std::vector<double> x(size_t(m.dim()));
    pack(m, p, x.data());
    const double e = direct_objective(t, unpack(m, x.data()));
    EXPECT_NEAR(obj.value(x.data()), e, 1e-10 * e) << "normals " << normals;
  }
}

TEST(SampleWeights, WeightsFromSigmaAreNormalisedAndChecked) {
  TexelData t = synthesize(ceramic_truth(0.5), directions(), 0.02, 1, 1);
  ASSERT_EQ(t.sigma.size(), t.size());
  SampleWeightSettings s{.mode = SampleWeighting::Sigma};
  set_sample_weights(t, s, "test");
  ASSERT_EQ(t.weight.size(), t.size());
  double mean_sq = 0;
  for (double w : t.weight) mean_sq += w * w;
  EXPECT_NEAR(mean_sq / double(t.size()), 1.0, 1e-12);
  // The weight follows 1 / (sigma^2 + (relative level)^2): a sample's weight ratio to another.
  const std::vector<double> level = sample_levels(t);
  auto v = [&](size_t j) { return t.sigma[j] * t.sigma[j] + std::pow(s.relative * level[j], 2); };
  EXPECT_NEAR(t.weight[3] * t.weight[3] / (t.weight[7] * t.weight[7]), v(7) / v(3), 1e-12 * v(7) / v(3));
  // None clears them.
  set_sample_weights(t, {.mode = SampleWeighting::None}, "test");
  EXPECT_TRUE(t.weight.empty());
  // Sigma weights without sigmas, a bad setting, a bad mode name: errors that say so.
  TexelData bare = t;
  bare.sigma.clear();
  try {
    set_sample_weights(bare, s, "texel 9");
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("texel 9: sample weights from sigma need a samples file of version 3"),
              std::string::npos)
        << e.what();
  }
  EXPECT_THROW((SampleWeightSettings{.mode = SampleWeighting::Sigma, .relative = 0}.validate("x")), Error);
  EXPECT_THROW(parse_sample_weighting("huber", "--sample-weights"), Error);
  TexelData neg = t;
  neg.sigma[4] = -0.1;
  EXPECT_THROW(neg.validate("x"), Error);
  // And the settings survive fit.json.
  FitSettings f = preset("fast", Method::CIDER);
  f.sample_weights.relative = 0.25;
  const FitSettings back = FitSettings::from_json(f.to_json(), "test");
  EXPECT_EQ(back.sample_weights.mode, SampleWeighting::Sigma);
  EXPECT_EQ(back.sample_weights.relative, 0.25);
  EXPECT_EQ(preset("paper-ceramic", Method::CIDER).sample_weights.mode, SampleWeighting::None);
}

// Samples whose noise differs from one to the next, each with its sigma known (as the
// resampler estimates it): a fifth of them, chosen at random, 25% relative noise, the others
// 1%. Weighted by sigma the fits recover the truth's BRDF at the observed directions much
// better than unweighted.
TEST(SampleWeights, WeightedFitsRecoverBetterWhereNoiseIsUneven) {
  std::vector<double> err_weighted, err_plain;
  for (int i = 0; i < 8; ++i) {
    const Params truth = ceramic_truth(i / 7.0);
    TexelData t = synthesize(truth, directions(), 0.0, 1, uint64_t(i));
    std::mt19937_64 g(uint64_t(100 + i));
    std::normal_distribution<double> N(0, 1);
    std::uniform_real_distribution<double> U(0, 1);
    for (size_t j = 0; j < t.size(); ++j) {
      const double rel = U(g) < 0.2 ? 0.25 : 0.01, level = (t.r[j] + t.g[j] + t.b[j]) / 3;
      for (auto* ch : {&t.r, &t.g, &t.b}) (*ch)[j] *= 1 + rel * N(g);
      t.sigma[j] = rel * level;
    }
    for (const bool weigh : {true, false}) {
      FitSettings s = preset("fast", Method::CIDER);
      s.sample_weights.mode = weigh ? SampleWeighting::Sigma : SampleWeighting::None;
      // The sigmas are exact here: the relative term (for errors a sigma cannot see) small,
      // so the weights are nearly 1 / sigma^2.
      s.sample_weights.relative = 0.01;
      const TexelFit f = fit_texel(t, s, nullptr);
      (weigh ? err_weighted : err_plain).push_back(observed_error(t, f.params, truth));
    }
  }
  std::sort(err_weighted.begin(), err_weighted.end());
  std::sort(err_plain.begin(), err_plain.end());
  const double med_w = (err_weighted[3] + err_weighted[4]) / 2, med_p = (err_plain[3] + err_plain[4]) / 2;
  RecordProperty("brdf_error_median_weighted", std::to_string(med_w));
  RecordProperty("brdf_error_median_unweighted", std::to_string(med_p));
  EXPECT_LT(med_w, 0.5 * med_p) << "weighted " << med_w << ", unweighted " << med_p;
}
