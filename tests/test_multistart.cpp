// The exponent grid's closed-form starts (grid_starts.h) and the multi-start LM method
// (mslm) built on them.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "cider/fit/grid_starts.h"
#include "cider/fit/sample_weights.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic.h"

using namespace cider;
using namespace cider::fit;

namespace {
LafortuneLobe phong(double amplitude, double n) {
  const double c = std::pow(amplitude, 1.0 / n);
  return {-c, -c, c, n};
}

// A texel with a visible highlight: rig-like directions around the mirror of a tilted view.
TexelData texel_of(const Params& truth, double noise = 0, uint64_t seed = 1) {
  return synthesize(truth, rig_like_directions({0.02, 0.05, 0.03}, {0.3, 0.2, 0.93}, {0.95, 0, -0.3}), noise, seed, 7);
}
}  // namespace

TEST(GridStarts, ExponentsArePowersOfTwoWithinTheBounds) {
  Bounds b;
  const std::vector<double> ns = grid_exponents(b);
  ASSERT_EQ(ns.size(), 14u);  // 1 .. 8192 within [1, 1e4]
  for (size_t i = 0; i < ns.size(); ++i) EXPECT_EQ(ns[i], std::ldexp(1.0, int(i)));
  b.n_lo = 3;
  b.n_hi = 40;
  EXPECT_EQ(grid_exponents(b), (std::vector<double>{3, 6, 12, 24}));
}

// Phong-like lobes at grid exponents are recovered exactly, rho_d and amplitudes by the
// closed form, and every returned score is the objective the fitter computes (independently:
// Objective::value on the returned parameters), with and without sample weights.
TEST(GridStarts, RecoverPhongLikeLobesOnTheGridAndScoreThemExactly) {
  Params truth;
  truth.rho_d = {0.35, 0.25, 0.15};
  truth.lobe_count = 2;
  truth.lobes[0] = phong(0.2, 8);
  truth.lobes[1] = phong(3.0, 256);
  TexelData t = texel_of(truth);
  const ModelSpec m{.lobes = 2};
  for (const bool weighted : {false, true}) {
    if (weighted) {  // arbitrary positive weights: the moments must carry them
      t.weight.resize(t.size());
      for (size_t j = 0; j < t.size(); ++j) t.weight[j] = 0.5 + 0.01 * double(j % 97);
    }
    const std::vector<GridStart> g = phong_grid_starts(t, m, Bounds{}, 5);
    ASSERT_EQ(g.size(), 5u);
    EXPECT_LT(g[0].objective, 1e-9);  // zero up to the moments' cancellation (sum |I|^2 ~ 1e2)
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(g[0].params.rho_d[c], truth.rho_d[c], 1e-9);
    for (int k = 0; k < 2; ++k) {
      EXPECT_EQ(g[0].params.lobes[k].n, truth.lobes[k].n);
      EXPECT_NEAR(g[0].params.lobes[k].cz, truth.lobes[k].cz, 1e-9);
    }
    const Objective obj(t, m);
    std::vector<double> x(size_t(m.dim()));
    for (size_t i = 0; i < g.size(); ++i) {
      if (i > 0) {
        EXPECT_LE(g[i - 1].objective, g[i].objective);
      }
      pack(m, g[i].params, x.data());
      EXPECT_NEAR(g[i].objective, obj.value(x.data()), 1e-9 * (1 + obj.value(x.data()))) << "grid point " << i;
    }
  }
  // One lobe: the grid's single-lobe points.
  const std::vector<GridStart> one = phong_grid_starts(t, ModelSpec{.lobes = 1}, Bounds{}, 3);
  ASSERT_EQ(one.size(), 3u);
  EXPECT_EQ(one[0].params.lobe_count, 1);
}

// With the peak bound, no grid point's lobe exceeds (n + 2) / (2 pi) at its peak.
TEST(GridStarts, AmplitudesKeepThePeakBound) {
  Params truth;
  truth.rho_d = Vec3(0.1);
  truth.lobe_count = 1;
  truth.lobes[0] = phong(50.0, 64);  // above the bound (66 / 2 pi = 10.5)
  const TexelData t = texel_of(truth);
  const ModelSpec m{.lobes = 2, .peak_bound = true};
  for (const GridStart& g : phong_grid_starts(t, m, Bounds{}, 20))
    for (int k = 0; k < 2; ++k) {
      const LafortuneLobe& l = g.params.lobes[k];
      EXPECT_LE(std::pow(l.cz, l.n), (l.n + 2) / (2 * std::numbers::pi) * (1 + 1e-9));
    }
}

// mslm on the noise-free synthetic surface (2 lobes, not on the grid): the share of the
// texels whose lobes the samples saw that it recovers: 48 of 48 when written, the bound
// CIDER fast is held to (FitRecovery.FastPresetRecoversTwoLobesOnNearlyEveryTexel: 19 in 20).
TEST(MultiStartLm, RecoversMostObservedTwoLobeTexels) {
  SyntheticSurface s = synthetic_surface(8, 6, 2);
  FitSettings ms = preset("fast", Method::MultiStartLM);
  ms.sample_weights.mode = SampleWeighting::None;  // the synthetic texels carry no sigma
  opt::CaseBase base(size_t(ms.case_capacity));
  int observed = 0, recovered = 0;
  for (size_t i = 0; i < s.texels.size(); ++i) {
    const TexelFit f = fit_texel(s.texels[i], ms, &base);
    if (lobe_coverage(s.truth[i], s.texels[i])[0] < 0.5 || lobe_coverage(s.truth[i], s.texels[i])[1] < 0.5) continue;
    ++observed;
    recovered += brdf_error(f.params, s.truth[i]).relative < 1e-3;
  }
  ASSERT_GE(observed, 10);
  std::printf("mslm recovered %d of %d observed texels\n", recovered, observed);
  EXPECT_GE(recovered * 20, observed * 19) << recovered << " of " << observed;
}
