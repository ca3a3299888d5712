// The microfacet family (Lambert + GGX with Schlick's Fresnel) and its Trowbridge-Reitz
// distribution: normalisation of D and of the visible normals, the formula, reciprocity,
// energy, the glTF metallic-roughness mapping, and the sampling density (integral,
// chi-square against the histogram, albedo consistency).
#include <gtest/gtest.h>

#include <cmath>

#include "cider/error.h"
#include "cider/microfacet.h"
#include "cider/trowbridge_reitz.h"
#include "test_util.h"

using namespace cider;
using cider::test::dir;
using cider::test::kPi;
using cider::test::sphere_integral;

namespace {

Microfacet glossy(double alpha) {
  Microfacet m;
  m.rho_d = {0.30, 0.45, 0.20};
  m.f0 = {0.04, 0.04, 0.04};
  m.alpha = alpha;
  return m;
}

Vec3 mirror(const Vec3& wo) { return {-wo.x, -wo.y, wo.z}; }

}  // namespace

TEST(TrowbridgeReitz, DistributionAndVisibleNormalsAreNormalised) {
  for (double alpha : {0.05, 0.3, 0.8}) {
    const TrowbridgeReitz tr(alpha);
    // The projected microfacet area is the macro surface's: int D(wm) cos(theta_m) = 1.
    const double projected = sphere_integral(Vec3(0, 0, 1), [&](const Vec3& m) { return m.z > 0 ? tr.D(m) * m.z : 0.0; });
    EXPECT_NEAR(projected, 1.0, 2e-3) << "alpha " << alpha;
    for (double theta : {0.0, 0.7, 1.4}) {
      const Vec3 w = dir(theta, 0.3);
      // Over the normals facing w (back-facing ones are hidden; visible_pdf takes |w . wm|).
      const double visible =
          sphere_integral(Vec3(0, 0, 1), [&](const Vec3& m) { return m.z > 0 && glm::dot(w, m) > 0 ? tr.visible_pdf(w, m) : 0.0; });
      EXPECT_NEAR(visible, 1.0, 3e-3) << "alpha " << alpha << " theta " << theta;
    }
  }
}

TEST(Microfacet, EvaluatesTheFormula) {
  const Microfacet m = glossy(0.2);
  const Vec3 wo = dir(0.5, 0.2), wi = dir(0.8, 2.9);
  const Vec3 wm = glm::normalize(wi + wo);
  // D and G written out here (pbrt-v4's TrowbridgeReitzDistribution), independently of the class.
  const double a2 = m.alpha * m.alpha, c2 = wm.z * wm.z, t2 = (1 - c2) / c2;
  const double D = 1 / (kPi * a2 * c2 * c2 * (1 + t2 / a2) * (1 + t2 / a2));
  auto lambda = [&](const Vec3& w) { return (std::sqrt(1 + a2 * (1 - w.z * w.z) / (w.z * w.z)) - 1) / 2; };
  const double G = 1 / (1 + lambda(wo) + lambda(wi));
  const double F = 0.04 + 0.96 * std::pow(1 - glm::dot(wo, wm), 5);
  const Vec3 f = m.eval(wi, wo);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(f[c], m.rho_d[c] / kPi + F * D * G / (4 * wi.z * wo.z), 1e-14);
  EXPECT_EQ(m.eval(dir(1.7, 0), wo), Vec3(0.0)) << "below the horizon";
}

TEST(Microfacet, IsReciprocal) {
  const Microfacet m = glossy(0.15);
  std::mt19937_64 g(3);
  for (int k = 0; k < 200; ++k) {
    const Vec3 a = test::random_hemisphere(g), b = test::random_hemisphere(g);
    const Vec3 fab = m.eval(a, b), fba = m.eval(b, a);
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(fab[c], fba[c], 1e-12 * (1 + fab[c]));
  }
}

TEST(Microfacet, ConservesEnergyAndLosesOnlyWhatSingleScatteringMisses) {
  // A white mirror-like conductor (F0 = 1, no diffuse): the directional albedo is at most 1,
  // close to 1 when smooth and seen from above (little masking), lower when rough and grazing.
  for (double alpha : {0.05, 0.5}) {
    Microfacet m;
    m.rho_d = Vec3(0.0);
    m.f0 = Vec3(1.0);
    m.alpha = alpha;
    for (double theta : {0.1, 1.3}) {
      const Vec3 wo = dir(theta, 0.0);
      const double albedo = sphere_integral(mirror(wo), [&](const Vec3& w) { return w.z > 0 ? m.eval(w, wo).x * w.z : 0.0; });
      EXPECT_LE(albedo, 1.0 + 2e-3) << "alpha " << alpha << " theta " << theta;
      if (alpha < 0.1 && theta < 0.5) {
        EXPECT_GT(albedo, 0.98);
      }
      if (alpha > 0.4 && theta > 1.2) {
        EXPECT_LT(albedo, 0.95) << "rough and grazing: masking loses energy";
      }
    }
  }
}

TEST(Microfacet, MetallicRoughnessMapsLikeGltf) {
  const Vec3 base{0.8, 0.5, 0.2};
  const Microfacet dielectric = Microfacet::from_metallic_roughness(base, 0.0, 0.5);
  EXPECT_EQ(dielectric.rho_d, base);
  EXPECT_EQ(dielectric.f0, Vec3(0.04));
  EXPECT_DOUBLE_EQ(dielectric.alpha, 0.25);
  const Microfacet metal = Microfacet::from_metallic_roughness(base, 1.0, 0.3);
  EXPECT_EQ(metal.rho_d, Vec3(0.0));
  EXPECT_EQ(metal.f0, base);
  EXPECT_NO_THROW(metal.validate("x"));
  // glTF allows roughness 0 (a mirror); the family refuses what it cannot render or fit.
  try {
    Microfacet::from_metallic_roughness(base, 0.0, 0.0).validate("scene.gltf material 2");
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("scene.gltf material 2"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("alpha"), std::string::npos);
  }
  Microfacet bad = glossy(0.2);
  bad.f0.y = 1.2;
  EXPECT_THROW(bad.validate("x"), Error);
}

TEST(Microfacet, PdfIntegratesToOneMinusTheMisses) {
  for (double alpha : {0.02, 0.3}) {
    const Microfacet m = glossy(alpha);
    for (double theta : {0.2, 1.35}) {
      const Vec3 wo = dir(theta, 0.6);
      const double total = sphere_integral(mirror(wo), [&](const Vec3& w) { return m.pdf(wo, w); });
      // Reflected visible normals below the horizon are the misses: at most the specular share.
      const auto misses = test::sampled_albedo(200000, 9, [&](double u0, double u1, double u2) {
        return m.sample(wo, u0, u1, u2) ? 0.0 : 1.0;
      });
      EXPECT_NEAR(total, 1.0 - misses.mean, 4 * misses.sigma + 3e-3) << "alpha " << alpha << " theta " << theta;
    }
  }
}

TEST(Microfacet, SamplesMatchThePdfChiSquare) {
  for (double alpha : {0.05, 0.4}) {
    const Microfacet m = glossy(alpha);
    for (double theta : {0.3, 1.2}) {
      const Vec3 wo = dir(theta, 0.4);
      const auto r = test::sampling_chi_square(
          Frame::from_normal(mirror(wo)), [&](const Vec3& w) { return m.pdf(wo, w); },
          [&](double u0, double u1, double u2) {
            auto s = m.sample(wo, u0, u1, u2);
            return s ? std::optional<Vec3>(s->wi) : std::nullopt;
          });
      EXPECT_LT(r.unexpected, 20) << "samples where the density says there are none";
      EXPECT_LT(r.chi2, r.critical) << "alpha " << alpha << " theta " << theta << " dof " << r.dof;
    }
  }
}

TEST(Microfacet, SampleWeightsEstimateTheAlbedo) {
  const Microfacet m = glossy(0.1);
  for (double theta : {0.2, 1.2}) {
    const Vec3 wo = dir(theta, 1.1);
    const double truth = sphere_integral(mirror(wo), [&](const Vec3& w) { return w.z > 0 ? m.eval(w, wo).y * w.z : 0.0; });
    const auto e = test::sampled_albedo(400000, 5, [&](double u0, double u1, double u2) {
      auto s = m.sample(wo, u0, u1, u2);
      return s ? s->f.y * s->wi.z / s->pdf : 0.0;
    });
    ASSERT_TRUE(std::isfinite(e.mean));
    EXPECT_NEAR(e.mean, truth, 4 * e.sigma + 1e-3 * truth) << "theta " << theta;
  }
}
