// Fitting the microfacet family: its objective against Microfacet::eval (the one
// definition), the Jacobian against finite differences, the projected rho_d as the least
// squares one, recovery of known parameters by every registered method, and texels.csv.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "cider/error.h"
#include "cider/fit/model.h"
#include "cider/fit/samples_file.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic.h"
#include "test_util.h"

using namespace cider;
using namespace cider::fit;

namespace {

Params microfacet_truth(const Vec3& rho, const Vec3& f0, double alpha, double na = 0, double nb = 0) {
  Params p;
  p.family = Family::Microfacet;
  p.lobe_count = 0;
  p.rho_d = rho;
  p.f0 = f0;
  p.alpha = alpha;
  p.normal_a = na;
  p.normal_b = nb;
  return p;
}

TexelData rig_texel(const Params& truth, uint64_t id = 0) {
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  return synthesize(truth, dirs, 0, 3, id);
}

ModelSpec microfacet_spec(bool normals, bool project = false) {
  return ModelSpec{.family = Family::Microfacet, .lobes = 1, .normals = normals, .project_diffuse = project};
}

std::vector<double> random_point(const ModelSpec& m, std::mt19937_64& g) {
  std::vector<double> lo, hi, x(size_t(m.dim()));
  Bounds{}.lower_upper(m, lo, hi);
  std::uniform_real_distribution<double> U(0, 1);
  for (int i = 0; i < m.dim(); ++i) x[size_t(i)] = lo[size_t(i)] + U(g) * (hi[size_t(i)] - lo[size_t(i)]);
  return x;
}

}  // namespace

// The residuals are I - w f_r with f_r = Microfacet::eval in the fitted frame, and w the
// irradiance ratio: without a normal offset, f_r directly; with one, predict_sample.
TEST(FitMicrofacet, ObjectiveIsMicrofacetEval) {
  const TexelData t = rig_texel(microfacet_truth({0.3, 0.2, 0.1}, {0.05, 0.4, 0.9}, 0.2));
  std::mt19937_64 g(5);
  for (bool normals : {false, true}) {
    const ModelSpec m = microfacet_spec(normals);
    ASSERT_EQ(m.dim(), normals ? 9 : 7);
    const Objective obj(t, m);
    for (int trial = 0; trial < 20; ++trial) {
      const std::vector<double> x = random_point(m, g);
      const Params p = unpack(m, x.data());
      std::vector<double> r(3 * t.size());
      obj.residuals(x.data(), r.data());
      double e = 0, max_diff = 0;
      for (size_t j = 0; j < t.size(); ++j) {
        const double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
        const Vec3 direct = p.microfacet().eval({wi[0], wi[1], wi[2]}, {wo[0], wo[1], wo[2]});
        const auto f = normals ? predict_sample(p, wi, wo) : std::array<double, 3>{direct.x, direct.y, direct.z};
        const double I[3] = {t.r[j], t.g[j], t.b[j]};
        for (int c = 0; c < 3; ++c) {
          max_diff = std::max(max_diff, std::abs(r[3 * j + c] - (I[c] - f[size_t(c)])) / (1 + std::abs(f[size_t(c)])));
          e += (I[c] - f[size_t(c)]) * (I[c] - f[size_t(c)]);
        }
      }
      EXPECT_LT(max_diff, 1e-12) << "normals " << normals << " trial " << trial;
      EXPECT_NEAR(obj.value(x.data()), e, 1e-10 * (1 + e));
      EXPECT_EQ(obj.value_f32(x.data()), obj.value(x.data()));  // no single-precision kernel
    }
  }
}

// The rho_d and F0 columns are analytic; the ln alpha and normal columns are the objective's
// own central differences (step 1e-6), so against them this checks their placement and step.
TEST(FitMicrofacet, JacobianMatchesFiniteDifferences) {
  const TexelData t = rig_texel(microfacet_truth({0.3, 0.2, 0.1}, {0.05, 0.4, 0.9}, 0.2, 0.05, -0.03));
  std::mt19937_64 g(11);
  for (bool normals : {false, true}) {
    const ModelSpec m = microfacet_spec(normals);
    const Objective obj(t, m);
    const size_t M = 3 * t.size(), D = size_t(m.dim());
    for (int trial = 0; trial < 10; ++trial) {
      std::vector<double> x = random_point(m, g), r(M), jac(M * D), rp(M), rm(M);
      obj.residuals(x.data(), r.data(), jac.data());
      for (size_t col = 0; col < D; ++col) {
        const double h = 1e-5;
        std::vector<double> xp = x, xm = x;
        xp[col] += h;
        xm[col] -= h;
        obj.residuals(xp.data(), rp.data());
        obj.residuals(xm.data(), rm.data());
        double scale = 0, err = 0;
        for (size_t i = 0; i < M; ++i) {
          const double fd = (rp[i] - rm[i]) / (2 * h);
          scale = std::max(scale, std::abs(fd));
          err = std::max(err, std::abs(fd - jac[col * M + i]));
        }
        EXPECT_LT(err, 1e-5 * (1 + scale)) << "normals " << normals << " column " << col << " trial " << trial;
      }
    }
  }
}

// With rho_d projected out, the objective is the minimum over rho_d (inside [0, 1]) and
// rho_out is that minimiser.
TEST(FitMicrofacet, ProjectedDiffuseIsTheLeastSquaresRho) {
  const TexelData t = rig_texel(microfacet_truth({0.3, 0.2, 0.1}, {0.05, 0.4, 0.9}, 0.2));
  const ModelSpec proj = microfacet_spec(false, true), full = microfacet_spec(false);
  const Objective op(t, proj), of(t, full);
  const std::vector<double> xs = {0.1, 0.3, 0.7, std::log(0.25)};
  double rho[3];
  const double e = op.value(xs.data(), rho);
  std::vector<double> xf = {rho[0], rho[1], rho[2], xs[0], xs[1], xs[2], xs[3]};
  EXPECT_NEAR(of.value(xf.data()), e, 1e-12 * (1 + e));
  for (int c = 0; c < 3; ++c)
    for (double d : {-0.01, 0.01}) {
      std::vector<double> xd = xf;
      xd[size_t(c)] = std::clamp(xd[size_t(c)] + d, 0.0, 1.0);
      EXPECT_GE(of.value(xd.data()), e * (1 - 1e-12));
    }
}

// Noise-free samples of known parameters (a dielectric, a rough metal, a sharp coloured
// lobe, a tilted normal): every registered method recovers the BRDF.
TEST(FitMicrofacet, EveryMethodRecoversKnownParameters) {
  const std::vector<Params> truths = {
      microfacet_truth({0.4, 0.3, 0.2}, Vec3(0.04), 0.3),
      microfacet_truth(Vec3(0.0), {0.9, 0.6, 0.3}, 0.5),
      microfacet_truth({0.1, 0.3, 0.5}, {0.2, 0.3, 0.4}, 0.12),
  };
  for (const MethodInfo& method : methods()) {
    FitSettings s = preset("fast", method.method);
    s.model.family = Family::Microfacet;
    s.model.lobes = 1;
    s.validate("test");
    opt::CaseBase base(40);
    for (size_t i = 0; i < truths.size(); ++i) {
      const TexelData t = rig_texel(truths[i], i);
      const TexelFit f = fit_texel(t, s, &base);
      ASSERT_EQ(f.params.family, Family::Microfacet);
      EXPECT_EQ(f.status, TexelStatus::Ok) << method.name << " texel " << i;
      EXPECT_LT(brdf_error(f.params, truths[i]).relative, 1e-4) << method.name << " texel " << i;
      EXPECT_NEAR(f.params.alpha, truths[i].alpha, 1e-3 * truths[i].alpha) << method.name << " texel " << i;
    }
  }
  // The tilted normal, co-estimated.
  const Params tilted = microfacet_truth({0.3, 0.3, 0.3}, Vec3(0.3), 0.2, 0.1, -0.05);
  FitSettings s = preset("fast", Method::CIDER);
  s.model = microfacet_spec(true, true);
  const TexelFit f = fit_texel(rig_texel(tilted), s, nullptr);
  EXPECT_LT(brdf_error(f.params, tilted).relative, 1e-4);
  EXPECT_NEAR(f.params.normal_a, 0.1, 1e-4);
  EXPECT_NEAR(f.params.normal_b, -0.05, 1e-4);
}

// texels.csv names the family's columns and reads back as the family; a microfacet model
// with more lobes is refused.
TEST(FitMicrofacet, CsvColumnsAndSettings) {
  const auto dir = test::temp_dir("fit_microfacet");
  const std::vector<Params> truths = {microfacet_truth({0.4, 0.3, 0.2}, Vec3(0.04), 0.3),
                                      microfacet_truth({0.1, 0.1, 0.1}, {0.9, 0.7, 0.2}, 0.15)};
  SamplesFile file;
  for (size_t i = 0; i < truths.size(); ++i) file.add(TexelRecord{.id = i}, to_records(rig_texel(truths[i], i)));
  write_samples((dir / "s.bin").string(), file);
  FitSettings lm = preset("fast", Method::LM);
  lm.model = microfacet_spec(false);
  fit_samples_file((dir / "s.bin").string(), lm, {.out_dir = (dir / "fit").string(), .progress = false});
  const SurfaceFit read = read_surface_fit((dir / "fit").string());
  EXPECT_EQ(read.model.family, Family::Microfacet);
  ASSERT_EQ(read.texels.size(), truths.size());
  for (size_t i = 0; i < truths.size(); ++i) {
    EXPECT_EQ(read.texels[i].params.family, Family::Microfacet);
    EXPECT_LT(brdf_error(read.texels[i].params, truths[i]).relative, 1e-6) << i;
  }

  const ModelSpec m = microfacet_spec(false);
  EXPECT_NE(csv_header(m).find("rho_b,f0_r,f0_g,f0_b,alpha,normal_theta_deg"), std::string::npos) << csv_header(m);
  FitSettings s = preset("fast", Method::LM);
  s.model.family = Family::Microfacet;
  s.model.lobes = 2;
  EXPECT_THROW(s.validate("test"), Error);
  s.model.lobes = 1;
  const FitSettings back = FitSettings::from_json(s.to_json(), "test");
  EXPECT_EQ(back.model.family, Family::Microfacet);
  EXPECT_EQ(back.to_json(), s.to_json());
}
