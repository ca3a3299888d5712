// The Lambert + Lafortune BRDF: values against the formula, reciprocity, clamping, the
// sampling density (integral, chi-square against the histogram, albedo consistency) and
// numerical stability of very sharp lobes.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "cider/error.h"
#include "cider/lafortune.h"
#include "test_util.h"

using namespace cider;
using cider::test::dir;
using cider::test::kPi;
using cider::test::sphere_integral;

namespace {

Lafortune glaze() {  // the figurine's celadon glaze: broad lobe + sharp highlight
  Lafortune b;
  b.rho_d = {0.42, 0.55, 0.45};
  b.lobe_count = 2;
  double c1 = std::pow(0.10 * 14 / (2 * kPi), 1.0 / 12), c2 = std::pow(0.25 * 302 / (2 * kPi), 1.0 / 300);
  b.lobes[0] = {-c1, -c1, c1, 12};
  b.lobes[1] = {-c2, -c2, c2, 300};
  return b;
}

Lafortune sharp_lobe_only(double n) {
  Lafortune b;
  b.rho_d = Vec3(0.0);
  b.lobe_count = 1;
  double c = std::pow((n + 2) / (2 * kPi), 1.0 / n);
  b.lobes[0] = {-c, -c, c, n};
  return b;
}

Vec3 lobe_axis(const LafortuneLobe& l, const Vec3& wo) {
  return glm::normalize(Vec3{l.cx * wo.x, l.cy * wo.y, l.cz * wo.z});
}

}  // namespace

TEST(Lafortune, EvaluatesTheFormula) {
  Lafortune b;
  b.rho_d = {0.3, 0.5, 0.7};
  b.lobe_count = 2;
  b.lobes[0] = {-0.9, -0.8, 0.95, 10};
  b.lobes[1] = {0.5, 0.5, 0.6, 3.5};
  Vec3 wi = glm::normalize(Vec3{0.3, -0.2, 0.9}), wo = glm::normalize(Vec3{-0.4, 0.1, 0.8});
  double base0 = -0.9 * wi.x * wo.x - 0.8 * wi.y * wo.y + 0.95 * wi.z * wo.z;
  double base1 = 0.5 * wi.x * wo.x + 0.5 * wi.y * wo.y + 0.6 * wi.z * wo.z;
  ASSERT_GT(base0, 0);
  ASSERT_GT(base1, 0);
  double spec = std::pow(base0, 10) + std::pow(base1, 3.5);
  Vec3 f = b.eval(wi, wo);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(f[c], b.rho_d[c] / kPi + spec, 1e-13 * f[c]);
  // Below either horizon the BRDF is zero.
  EXPECT_EQ(b.eval({wi.x, wi.y, -wi.z}, wo), Vec3(0.0));
  EXPECT_EQ(b.eval(wi, {wo.x, wo.y, -wo.z}), Vec3(0.0));
}

TEST(Lafortune, NegativeBaseIsClampedToZero) {
  Lafortune b;
  b.lobe_count = 1;
  Vec3 wi = glm::normalize(Vec3{0.6, 0.0, 0.8}), wo = glm::normalize(Vec3{0.6, 0.0, 0.8});
  // Forward lobe (Cx < 0) at retro-reflection has a negative base: exactly 0 for any n,
  // no NaN for non-integer n and no mirrored lobe for even n.
  for (double n : {2.0, 2.5, 7.3, 1e4}) {
    b.lobes[0] = {-1.0, -1.0, 0.2, n};
    double v = Lafortune::lobe_value(b.lobes[0], wi, wo);
    EXPECT_EQ(v, 0.0) << "n = " << n;
    EXPECT_FALSE(std::isnan(b.eval(wi, wo).x));
  }
}

TEST(Lafortune, IsReciprocal) {
  Lafortune b = glaze();
  std::mt19937_64 g(3);
  for (int k = 0; k < 10000; ++k) {
    Vec3 wi = test::random_hemisphere(g), wo = test::random_hemisphere(g);
    Vec3 a = b.eval(wi, wo), c = b.eval(wo, wi);
    for (int ch = 0; ch < 3; ++ch) ASSERT_NEAR(a[ch], c[ch], 1e-12 * std::max(1.0, a[ch]));
  }
}

TEST(Lafortune, PdfIntegratesToOneOverTheSphere) {
  for (double wo_theta : {0.2, 0.9, 1.45}) {  // 1.45 rad: grazing view
    Vec3 wo = dir(wo_theta, 0.7);
    for (const Lafortune& b : {glaze(), sharp_lobe_only(1e4)}) {
      Vec3 axis = lobe_axis(b.lobes[b.lobe_count - 1], wo);
      double total = sphere_integral(axis, [&](const Vec3& w) { return b.pdf(wo, w); });
      EXPECT_NEAR(total, 1.0, 2e-3) << "wo theta " << wo_theta << " lobes " << b.lobe_count;
    }
  }
}

// Chi-square test of the sampled directions against the density (as pbrt and Mitsuba do):
// bins in a frame around the sharp lobe's axis, expected counts by quadrature of pdf over
// each bin; draws that fall below the horizon are counted in one extra bin.
TEST(Lafortune, SamplesMatchThePdfChiSquare) {
  for (double wo_theta : {0.3, 1.3}) {
    Lafortune b = glaze();
    Vec3 wo = dir(wo_theta, 0.4);
    const auto r = test::sampling_chi_square(
        Frame::from_normal(lobe_axis(b.lobes[1], wo)), [&](const Vec3& w) { return b.pdf(wo, w); },
        [&](double u0, double u1, double u2) {
          auto s = b.sample(wo, u0, u1, u2);
          return s ? std::optional<Vec3>(s->wi) : std::nullopt;
        });
    EXPECT_LT(r.unexpected, 20) << "samples where the density says there are none";
    EXPECT_LT(r.chi2, r.critical) << "wo theta " << wo_theta << " dof " << r.dof;
  }
}

// E[f cos / pdf] under the sampler equals the albedo integral computed by quadrature.
TEST(Lafortune, SampleWeightsEstimateTheAlbedo) {
  Lafortune b = glaze();
  for (double wo_theta : {0.2, 1.2}) {
    Vec3 wo = dir(wo_theta, 1.1);
    double truth = sphere_integral(lobe_axis(b.lobes[1], wo), [&](const Vec3& w) { return w.z > 0 ? b.eval(w, wo).y * w.z : 0.0; });
    const auto e = test::sampled_albedo(400000, 5, [&](double u0, double u1, double u2) {
      auto s = b.sample(wo, u0, u1, u2);
      return s ? s->f.y * s->wi.z / s->pdf : 0.0;
    });
    ASSERT_TRUE(std::isfinite(e.mean));
    EXPECT_NEAR(e.mean, truth, 4 * e.sigma + 1e-3 * truth) << "wo theta " << wo_theta;
  }
}

TEST(Lafortune, SharpLobeIsStableAtN1e4) {
  const double n = 1e4;
  Lafortune b = sharp_lobe_only(n);
  Vec3 wo = dir(0.6, 0.3);
  Vec3 mirror{-wo.x, -wo.y, wo.z};
  // Peak value C^n = (n + 2) / (2 pi) without overflow.
  EXPECT_NEAR(b.eval(mirror, wo).x, (n + 2) / (2 * kPi), 1e-6 * (n + 2) / (2 * kPi));
  // Far from the peak the lobe underflows to exactly 0: no NaN, no Inf.
  std::mt19937_64 g(9);
  for (int k = 0; k < 100000; ++k) {
    Vec3 wi = test::random_hemisphere(g);
    double v = b.eval(wi, wo).x, p = b.pdf(wo, wi);
    ASSERT_TRUE(std::isfinite(v) && v >= 0);
    ASSERT_TRUE(std::isfinite(p) && p >= 0);
  }
  // Samples keep the lobe's spread: for a cos^n lobe E[1 - cos a] = 1 / (n + 2); they do
  // not collapse onto the axis, and their weights are finite.
  Vec3 axis = lobe_axis(b.lobes[0], wo);
  std::uniform_real_distribution<double> U(0, 1);
  const int N = 200000;
  double sum = 0, sum2 = 0;
  int on_axis = 0, valid = 0;
  for (int k = 0; k < N; ++k) {
    auto s = b.sample(wo, U(g), U(g), U(g));
    if (!s) continue;
    ++valid;
    double w = s->f.x * s->wi.z / s->pdf;
    ASSERT_TRUE(std::isfinite(w));
    double d = 1.0 - glm::dot(s->wi, axis);
    if (d == 0.0) ++on_axis;
    sum += d;
    sum2 += d * d;
  }
  ASSERT_EQ(valid, N);  // the lobe is far from the horizon
  double mean = sum / N, sigma = std::sqrt((sum2 / N - mean * mean) / N);
  EXPECT_NEAR(mean, 1.0 / (n + 2), 4 * sigma);
  EXPECT_LT(on_axis, N / 1000);
}

TEST(Lafortune, ValidateRejectsImpossibleParameters) {
  Lafortune b = glaze();
  EXPECT_NO_THROW(b.validate("x"));
  Lafortune bad = b;
  bad.rho_d.y = 1.5;
  EXPECT_THROW(bad.validate("x"), Error);
  bad = b;
  bad.lobes[0].n = -1;
  EXPECT_THROW(bad.validate("x"), Error);
  bad = b;
  bad.lobes[1].cz = 2.0;
  bad.lobes[1].n = 5000;  // 2^5000 overflows double
  try {
    bad.validate("scene.gltf");
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("scene.gltf"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("cap"), std::string::npos);
  }
  // A scene's lobe must stay below the cap (so it is never silently capped): 1.1^300 = e^28.6
  // passes, 1.1^320 = e^30.5 does not.
  bad = b;
  bad.lobes[1] = {-1.1, -1.1, 1.1, 300};
  EXPECT_NO_THROW(bad.validate("x"));
  bad.lobes[1].n = 320;
  EXPECT_THROW(bad.validate("x"), Error);
}

TEST(Lafortune, PowersAreCappedAlike) {
  // One lobe well past the cap (a fitted lobe may be): every evaluation path gives e^kLogCap,
  // below the cap they give the formula.
  Lafortune b;
  b.lobe_count = 1;
  b.lobes[0] = {0, 0, 1.5, 1000};  // 1.5^1000 = e^405
  const Vec3 up{0, 0, 1};
  const double cap = std::exp(Lafortune::kLogCap);
  EXPECT_DOUBLE_EQ(Lafortune::kCapValue, cap);
  EXPECT_DOUBLE_EQ(Lafortune::lobe_power(1.5, 1000), cap);
  EXPECT_DOUBLE_EQ(Lafortune::lobe_value(b.lobes[0], up, up), cap);
  EXPECT_DOUBLE_EQ(b.eval(up, up).x, cap);
  EXPECT_DOUBLE_EQ(Lafortune::lobe_peak(b.lobes[0]), cap);
  // Below the cap: the formula.
  EXPECT_DOUBLE_EQ(Lafortune::lobe_power(0.99, 1000), std::pow(0.99, 1000));
  b.lobes[0].n = 20;  // 1.5^20 = e^8.1
  const Vec3 wi = glm::normalize(Vec3(0.1, 0.0, 1.0));
  EXPECT_NEAR(b.eval(wi, up).x, std::pow(1.5 * wi.z, 20), 1e-13 * std::pow(1.5 * wi.z, 20));
  EXPECT_NEAR(Lafortune::lobe_value(b.lobes[0], wi, up), std::pow(1.5 * wi.z, 20), 1e-13 * std::pow(1.5 * wi.z, 20));
  EXPECT_DOUBLE_EQ(Lafortune::lobe_power(0.0, 10), 0.0);
  EXPECT_DOUBLE_EQ(Lafortune::lobe_power(-0.5, 10), 0.0);
}
