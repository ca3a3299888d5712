// Recovery of known parameters from synthetic rig-like texels, surface fitting determinism,
// the hard cases, and the samples file.
#include <gtest/gtest.h>

#include <thread>
#include <tuple>
#include <nlohmann/json.hpp>
#include <tbb/task_arena.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "cider/error.h"
#include "cider/files.h"
#include "cider/isa.h"
#include "cider/rng.h"
#include "cider/fit/samples_file.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic_file.h"
#include "cider/fit/synthetic.h"
#include "test_util.h"

using namespace cider;
using namespace cider::fit;

namespace {

// A lobe is identifiable only if some sample lies inside it: the largest value of lobe k
// over the samples is at least half its peak (its value at the mirror direction of the
// sample's own wo). Sharp highlights are seen by few texels of the rig.
bool lobe_observed(const Params& p, int k, const TexelData& t) {
  const LafortuneLobe& l = p.lobes[k];
  for (size_t j = 0; j < t.size(); ++j) {
    double v = std::pow(std::max(0.0, l.cx * t.wix[j] * t.wox[j] + l.cy * t.wiy[j] * t.woy[j] + l.cz * t.wiz[j] * t.woz[j]), l.n);
    double peak = std::pow(std::abs(l.cz) * (t.wox[j] * t.wox[j] + t.woy[j] * t.woy[j] + t.woz[j] * t.woz[j]), l.n);
    if (v > 0.5 * peak) return true;
  }
  return false;
}

struct Case {
  TexelData texel;
  Params truth;
};

// Texels of the synthetic surface whose lobes are all observed.
std::vector<Case> observed_texels(int lobes, size_t want) {
  SyntheticSurface s = synthetic_surface(8, 6, lobes);
  std::vector<Case> out;
  for (size_t i = 0; i < s.texels.size() && out.size() < want; ++i) {
    bool ok = true;
    for (int k = 0; k < s.truth[i].lobe_count; ++k) ok = ok && lobe_observed(s.truth[i], k, s.texels[i]);
    if (ok) out.push_back({s.texels[i], s.truth[i]});
  }
  return out;
}

}  // namespace

// Without a polish, so DE's own result is checked: selection by the float objective (the
// default) recovers the truth as the double one does, in most seeds. Without a polish DE ends
// in a local minimum for some seeds, so the claim is a rate: seeds with all three texels
// within 1e-3, over seeds 1-8 (the test prints them; the same on every kernel level): jDE 6
// float / 8 double, CIDER 5 / 6. Required: half the seeds for every pair (seed 1, the one this
// test used to check alone, is one of the float failures).
TEST(FitRecovery, JdeAndCiderRecoverTwoLobesNoiseFree) {
  auto cases = observed_texels(2, 3);
  ASSERT_EQ(cases.size(), 3u);
  for (Precision precision : {Precision::Float, Precision::Double})
    for (Method m : {Method::JDE, Method::CIDER}) {
      int recovered = 0;
      for (uint64_t seed = 1; seed <= 8; ++seed) {
        FitSettings s = preset("paper-ceramic", m);
        ASSERT_FALSE(s.polish);
        s.de_objective = precision;
        s.seed = seed;
        opt::CaseBase base(40);
        bool all = true;
        for (const Case& c : cases) {
          TexelFit f = fit_texel(c.texel, s, &base);
          all = all && f.status == TexelStatus::Ok && brdf_error(f.params, c.truth).relative < 1e-3;
          // The reported objective is the double one at the result.
          Objective obj(c.texel, ModelSpec{.lobes = 2});
          std::vector<double> x(obj.spec().dim());
          pack(obj.spec(), f.params, x.data());
          EXPECT_EQ(f.objective, obj.value(x.data()));
        }
        recovered += all;
      }
      std::printf("%s (%s): all three texels recovered for %d of 8 seeds\n", to_string(m), to_string(precision), recovered);
      EXPECT_GE(recovered, 4) << to_string(m) << " (" << to_string(precision) << ")";
      RecordProperty(std::string(to_string(m)) + "_" + to_string(precision) + "_seeds_recovered", std::to_string(recovered));
    }
}

TEST(FitRecovery, JdeAndCiderRecoverOneLobeNoiseFree) {
  auto cases = observed_texels(1, 2);
  ASSERT_EQ(cases.size(), 2u);
  for (Method m : {Method::JDE, Method::CIDER}) {
    FitSettings s = preset("paper-plastic", m);
    opt::CaseBase base(40);
    for (const Case& c : cases) {
      TexelFit f = fit_texel(c.texel, s, &base);
      EXPECT_LT(brdf_error(f.params, c.truth).relative, 1e-3) << to_string(m) << " texel " << c.texel.id;
    }
  }
}

// Our preset trades robustness for speed; its success rate on the observed texels of the
// synthetic surface is measured here (48/48 converged when it was tuned; the test allows
// one miss in twenty).
TEST(FitRecovery, FastPresetRecoversTwoLobesOnNearlyEveryTexel) {
  SyntheticSurface s = synthetic_surface(8, 6, 2);
  FitSettings fs = preset("fast", Method::CIDER);
  opt::CaseBase base(40);
  int observed = 0, recovered = 0;
  for (size_t i = 0; i < s.texels.size(); ++i) {
    TexelFit f = fit_texel(s.texels[i], fs, &base);
    if (!(lobe_observed(s.truth[i], 0, s.texels[i]) && lobe_observed(s.truth[i], 1, s.texels[i]))) continue;
    ++observed;
    recovered += brdf_error(f.params, s.truth[i]).relative < 1e-3;
  }
  ASSERT_GE(observed, 10);
  EXPECT_GE(recovered * 20, observed * 19) << recovered << " of " << observed;
  RecordProperty("fast_cider_recovered", std::to_string(recovered) + "/" + std::to_string(observed));
}

// LM (paper: 1 lobe) converges from its simple initial value on an easy single broad lobe,
// and, as the paper reports, cannot represent the two-lobe glaze: documented here.
TEST(FitRecovery, LmOneLobeEasyCaseAndItsLimits) {
  Params easy;
  easy.rho_d = {0.3, 0.4, 0.5};
  easy.lobe_count = 1;
  double c = std::pow(0.2 * 12 / (2 * test::kPi), 1.0 / 10);
  easy.lobes[0] = {-c, -c, c, 10};
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  TexelData t = synthesize(easy, dirs);
  FitSettings s = preset("paper-ceramic", Method::LM);
  ASSERT_EQ(s.model.lobes, 1);
  TexelFit f = fit_texel(t, s, nullptr);
  EXPECT_LT(brdf_error(f.params, easy).relative, 1e-6) << f.run.message;
  EXPECT_LT(f.run.iterations, 100);
  // The ceramic glaze (broad + sharp lobe) with one lobe: a biased fit, far above 1e-3.
  auto cases = observed_texels(2, 1);
  TexelFit g = fit_texel(cases[0].texel, s, nullptr);
  double rel = brdf_error(g.params, cases[0].truth).relative;
  EXPECT_GT(rel, 1e-2);
  RecordProperty("lm_one_lobe_on_two_lobe_glaze_relative_error", std::to_string(rel));
}

// Every registered method, by the name the command line uses: its search recovers an easy
// one-lobe texel (noise-free), stops for a stated reason, and the names round-trip.
TEST(FitRecovery, EveryRegisteredMethodRecoversAnEasyTexel) {
  Params easy;
  easy.rho_d = {0.3, 0.4, 0.5};
  easy.lobe_count = 1;
  const double c = std::pow(0.2 * 12 / (2 * test::kPi), 1.0 / 10);
  easy.lobes[0] = {-c, -c, c, 10};
  const TexelData t = synthesize(easy, rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54}));
  ASSERT_EQ(method_names().size(), methods().size());
  for (const MethodInfo& m : methods()) {
    EXPECT_EQ(parse_method(m.name), m.method);
    EXPECT_STREQ(to_string(m.method), m.name);
    FitSettings s = preset("fast", m.method);
    s.model.lobes = 1;
    EXPECT_EQ(s.model.project_diffuse, m.population_based) << m.name;
    opt::CaseBase base(size_t(s.case_capacity));
    const TexelFit f = fit_texel(t, s, &base);
    EXPECT_LT(brdf_error(f.params, easy).relative, 1e-4) << m.name << ": " << f.run.message;
    EXPECT_NE(f.run.termination, opt::Termination::NotRun) << m.name;
    EXPECT_EQ(base.size(), m.case_base ? 1u : 0u) << m.name << " keeps a case only with a case base";
  }
  try {
    parse_method("simplex");
    ADD_FAILURE() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(name_list(method_names())), std::string::npos) << e.what();
  }
}

TEST(FitRecovery, SurfaceFitIsIdenticalForOneAndTwoThreads) {
  SyntheticSurface s = synthetic_surface(4, 4, 2, 0.01);
  FitSettings fs = preset("fast", Method::CIDER);
  fs.jde.max_generations = 150;
  fs.tile_texels = 4;
  std::vector<TexelFit> a, b;
  tbb::task_arena(1).execute([&] { a = fit_texels(s.texels, fs); });
  tbb::task_arena(2).execute([&] { b = fit_texels(s.texels, fs); });
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].objective, b[i].objective) << "texel " << i;
    EXPECT_EQ(a[i].run.evaluations, b[i].run.evaluations);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(a[i].params.rho_d[c], b[i].params.rho_d[c]);
    for (int k = 0; k < 2; ++k) EXPECT_EQ(a[i].params.lobes[k].n, b[i].params.lobes[k].n);
  }
}

// All-black samples (a texel in shadow, a black material) are fitted exactly by rho_d = 0 and
// no lobe: not a poor fit, whatever the residual's round-off.
TEST(FitHardCases, AllBlackSamplesAreNotAPoorFit) {
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  TexelData black = synthesize(ceramic_truth(0.5), dirs);
  for (size_t j = 0; j < black.size(); ++j) black.r[j] = black.g[j] = black.b[j] = 0;
  // LM with the normal ends at an RMS of 2e-108 (measured), which the ratio test alone called poor.
  for (Method m : {Method::LM, Method::MultiStartLM, Method::JDE, Method::CIDER})
    for (bool normals : {false, true}) {
      FitSettings s = preset("fast", m);
      s.model.normals = normals;
      const TexelFit f = fit_texel(black, s, nullptr);
      EXPECT_NE(f.status, TexelStatus::PoorFit) << to_string(m) << (normals ? "+normals" : "") << ": rms " << f.rms;
      EXPECT_LT(f.rms, 1e-12) << to_string(m);
      for (int c = 0; c < 3; ++c) EXPECT_LT(f.params.rho_d[c], 1e-9) << to_string(m);
    }
}

TEST(FitHardCases, FewZeroAndSingleSamples) {
  FitSettings s = preset("fast", Method::CIDER);
  TexelData empty;
  EXPECT_EQ(fit_texel(empty, s, nullptr).status, TexelStatus::TooFewSamples);
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  dirs.resize(1);
  TexelData one = synthesize(ceramic_truth(0.5), dirs);
  TexelFit f = fit_texel(one, s, nullptr);
  EXPECT_EQ(f.status, TexelStatus::TooFewSamples);
  EXPECT_EQ(f.run.termination, opt::Termination::NotRun);
  // Allowed to fit one sample: no crash, no NaN (the problem is underdetermined).
  s.min_samples = 1;
  for (Method m : {Method::LM, Method::JDE}) {
    FitSettings q = preset("fast", m);
    q.min_samples = 1;
    q.jde.max_generations = 50;
    TexelFit g = fit_texel(one, q, nullptr);
    EXPECT_EQ(g.status, TexelStatus::Underdetermined) << "3 residuals";
    EXPECT_TRUE(std::isfinite(g.objective));
    for (int c = 0; c < 3; ++c) EXPECT_TRUE(std::isfinite(g.params.rho_d[c]));
  }
}

// Lobe coverage against its closed form: a Phong-like lobe C = (-c, -c, c) takes
// c^n cos^n(alpha) at a sample alpha away from the mirror direction, and its peak is c^n.
TEST(FitRecovery, LobeCoverageIsTheFractionOfThePeakTheSamplesSaw) {
  Params p;
  p.lobe_count = 1;
  const double c = 1.02, n = 20, deg = std::numbers::pi / 180;
  p.lobes[0] = {-c, -c, c, n};
  auto texel = [&](double alpha) {  // wo at 40 deg, wi at its mirror turned by alpha
    TexelData t;
    const double wo[3] = {std::sin(40 * deg), 0, std::cos(40 * deg)};
    const double wi[3] = {-std::sin((40 + alpha) * deg), 0, std::cos((40 + alpha) * deg)}, rgb[3] = {0.1, 0.1, 0.1};
    t.add(wi, wo, rgb);
    return t;
  };
  EXPECT_NEAR(lobe_coverage(p, texel(0))[0], 1.0, 1e-12);
  EXPECT_NEAR(lobe_coverage(p, texel(10))[0], std::pow(std::cos(10 * deg), n), 1e-12);
  EXPECT_NEAR(lobe_coverage(p, texel(30))[0], std::pow(std::cos(30 * deg), n), 1e-12);
}

// Statuses say what a fit can be trusted for: a texel the model explains is ok, one whose
// lobe no sample saw near its peak is lobe_unobserved, one with fewer residuals than
// parameters is underdetermined, one the model cannot explain (isolated spikes, no
// reflectance structure) is a poor fit; all keep their parameters.
TEST(FitRecovery, StatusesSayWhatAFitCanBeTrustedFor) {
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  FitSettings s = preset("fast", Method::JDE);
  s.min_samples = 1;
  // The rig-like directions miss the sharp lobe's peak (the truth's own coverage is 0.003):
  // the fit's second lobe is extrapolated, and says so. With three samples at mirror
  // directions added, both lobes are seen and the fit is ok.
  const TexelData rig_like = synthesize(ceramic_truth(0.5), dirs, 0.01);
  EXPECT_LT(lobe_coverage(ceramic_truth(0.5), rig_like)[1], kUnseenLobe);
  EXPECT_EQ(fit_texel(rig_like, s, nullptr).status, TexelStatus::LobeUnobserved);
  auto seen_dirs = dirs;
  for (double deg : {20.0, 35.0, 50.0}) {
    const double sn = std::sin(deg * std::numbers::pi / 180), cs = std::cos(deg * std::numbers::pi / 180);
    seen_dirs.push_back({-sn, 0, cs, sn, 0, cs});
  }
  const TexelData good = synthesize(ceramic_truth(0.5), seen_dirs, 0.01);
  const TexelFit good_fit = fit_texel(good, s, nullptr);
  const auto fit_seen = lobe_coverage(good_fit.params, good);
  EXPECT_EQ(good_fit.status, TexelStatus::Ok) << "fitted lobe coverage " << fit_seen[0] << ", " << fit_seen[1];
  const std::vector<std::array<double, 6>> three(dirs.begin(), dirs.begin() + 3);
  const TexelFit few = fit_texel(synthesize(ceramic_truth(0.5), three), s, nullptr);
  EXPECT_EQ(few.status, TexelStatus::Underdetermined) << "9 residuals, " << 3 + 4 * s.model.lobes << " parameters";
  TexelData spikes;
  for (size_t j = 0; j < dirs.size(); ++j) {
    const double v = splitmix64(j) % 10 == 0 ? 10.0 : 0.0, rgb[3] = {v, v, v};
    spikes.add(&dirs[j][0], &dirs[j][3], rgb);
    spikes.sigma.push_back(0);  // exact values: the fast preset weighs samples by sigma
  }
  const TexelFit poor = fit_texel(spikes, s, nullptr);
  EXPECT_EQ(poor.status, TexelStatus::PoorFit) << "rms " << poor.rms;
  // A sharp lobe that peaks where no sample looked, judged on the texel's samples: named
  // when it matters (its peak against the diffuse value), not when it is negligible.
  Params sharp;
  sharp.rho_d = {0.5, 0.5, 0.5};
  sharp.lobe_count = 1;
  sharp.lobes[0] = {-1.01, -1.01, 1.01, 300};  // peak 1.01^300 ~ 20 at the mirror direction
  std::vector<std::array<double, 6>> off;      // every sample > 25 deg from the mirror direction
  for (const auto& d : dirs)
    if (-d[0] * d[3] - d[1] * d[4] + d[2] * d[5] < std::cos(25 * std::numbers::pi / 180)) off.push_back(d);
  ASSERT_GT(off.size(), 20u);
  const TexelData unseen = synthesize(sharp, off);
  EXPECT_LT(lobe_coverage(sharp, unseen)[0], kUnseenLobe);
  EXPECT_EQ(judge_fit(sharp, unseen, 0.0, 7), TexelStatus::LobeUnobserved);
  std::vector<std::array<double, 6>> with_peak = off;  // plus one sample at the mirror direction
  const double s30 = 0.5, c30 = std::sqrt(0.75);
  with_peak.push_back({-s30, 0, c30, s30, 0, c30});
  EXPECT_EQ(judge_fit(sharp, synthesize(sharp, with_peak), 0.0, 7), TexelStatus::Ok) << "one sample sees the peak";
  Params faint = sharp;
  faint.lobes[0] = {-0.98, -0.98, 0.98, 300};  // peak 0.98^300 ~ 0.002, below 0.1 x rho_d / pi
  EXPECT_EQ(judge_fit(faint, synthesize(faint, off), 0.0, 7), TexelStatus::Ok) << "a negligible lobe is not named";
  for (TexelStatus st : {TexelStatus::Ok, TexelStatus::PoorFit, TexelStatus::Underdetermined, TexelStatus::TooFewSamples,
                         TexelStatus::LobeUnobserved})
    EXPECT_EQ(parse_texel_status(to_string(st), "test"), st);
  EXPECT_THROW(parse_texel_status("fine", "test"), Error);
}

TEST(FitHardCases, BlackSaturatedSharpAndGrazing) {
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  FitSettings s = preset("fast", Method::JDE);
  s.jde.max_generations = 200;
  // Black texel: rho_d = 0 and the objective reaches 0.
  Params black;
  black.lobe_count = 2;
  TexelData t = synthesize(black, dirs);
  TexelFit f = fit_texel(t, s, nullptr);
  EXPECT_LT(f.objective, 1e-20);
  for (int c = 0; c < 3; ++c) EXPECT_LT(f.params.rho_d[c], 1e-9);
  // A lobe at n = 9000, near the upper bound: finite, and the fit is close on the samples.
  Params sharp = ceramic_truth(0.0);
  double c = std::pow(0.3 * 9002 / (2 * test::kPi), 1.0 / 9000);
  sharp.lobes[1] = {-c, -c, c, 9000};
  TexelFit g = fit_texel(synthesize(sharp, dirs), s, nullptr);
  EXPECT_TRUE(std::isfinite(g.objective));
  for (int k = 0; k < 2; ++k) EXPECT_TRUE(std::isfinite(g.params.lobes[k].n) && g.params.lobes[k].n <= 1e4);
  // Grazing only: both directions within 6 degrees of the horizon.
  std::vector<std::array<double, 6>> g2;
  for (int j = 0; j < 60; ++j) {
    double zi = 0.01 + 0.09 * (j % 7) / 6.0, zo = 0.01 + 0.09 * (j % 5) / 4.0, pi_ = 0.1 * j, po = 0.37 * j + 2;
    double si = std::sqrt(1 - zi * zi), so = std::sqrt(1 - zo * zo);
    g2.push_back({si * std::cos(pi_), si * std::sin(pi_), zi, so * std::cos(po), so * std::sin(po), zo});
  }
  // The preset's full 1000 generations: with 200, whether jDE finds the basin depends on the
  // seed (measured over 20 seeds: 5/20 with the double objective, 11/20 with float; 20/20
  // for both at 1000).
  FitSettings grazing = s;
  grazing.jde.max_generations = 1000;
  TexelFit h = fit_texel(synthesize(ceramic_truth(0.5), g2), grazing, nullptr);
  EXPECT_TRUE(std::isfinite(h.objective));
  EXPECT_LT(h.rms, 1e-3);
  // Degenerate bounds: a parameter fixed by lo == hi stays there.
  FitSettings d = s;
  d.bounds.n_lo = d.bounds.n_hi = 20;
  TexelFit k = fit_texel(synthesize(ceramic_truth(0.5), dirs), d, nullptr);
  EXPECT_NEAR(k.params.lobes[0].n, 20, 1e-9);
  EXPECT_NEAR(k.params.lobes[1].n, 20, 1e-9);
}

TEST(SamplesFile, RoundTripAndBadInput) {
  auto dir = test::temp_dir("samples");
  SamplesFile f;
  f.header = {{"source", "test"}};
  SyntheticSurface s = synthetic_surface(3, 2, 2, 0.02);
  for (size_t i = 0; i < s.texels.size(); ++i) {
    TexelRecord tr;
    tr.id = s.texels[i].id;
    f.add(tr, to_records(s.texels[i]));
  }
  std::string path = (dir / "s.bin").string();
  write_samples(path, f);
  SamplesFile g = read_samples(path);
  EXPECT_EQ(g.header["source"], "test");
  ASSERT_EQ(g.texels.size(), 6u);
  EXPECT_EQ(g.texel(4).size(), s.texels[4].size());
  EXPECT_NEAR(g.texel(4).g[10], s.texels[4].g[10], 1e-6 * s.texels[4].g[10]);
  // Version 3: each sample's sigma (here the synthetic noise's) comes back.
  EXPECT_TRUE(g.has_sigma());
  ASSERT_EQ(g.texel(4).sigma.size(), s.texels[4].size());
  EXPECT_NEAR(g.texel(4).sigma[10], s.texels[4].sigma[10], 1e-6 * s.texels[4].sigma[10]);
  EXPECT_GT(s.texels[4].sigma[10], 0.0);
  // Creases (the header's normal_jump_deg, one angle per texel) reach each texel's data; a
  // list of another length, or a negative angle, is refused naming the file.
  {
    EXPECT_EQ(g.texel(2).normal_jump_deg, 0.0);  // none recorded
    SamplesFile c = f;
    c.header["normal_jump_deg"] = {0, 0, 12.5, 0, 0, 0};
    write_samples((dir / "creases.bin").string(), c);
    const SamplesFile r = read_samples((dir / "creases.bin").string());
    EXPECT_EQ(r.texel(2).normal_jump_deg, 12.5);
    EXPECT_EQ(r.texel(1).normal_jump_deg, 0.0);
    for (const auto& [name, jumps, says] :
         {std::tuple{"short", nlohmann::json{0, 1}, "normal_jump_deg must be an array of one value per texel (6)"},
          std::tuple{"negative", nlohmann::json{0, 0, -1, 0, 0, 0}, "normal_jump_deg[2] is not a finite angle >= 0"}}) {
      c.header["normal_jump_deg"] = jumps;
      const std::string bad = (dir / (std::string(name) + ".bin")).string();
      write_samples(bad, c);
      try {
        read_samples(bad);
        FAIL() << name;
      } catch (const Error& e) {
        EXPECT_NE(std::string(e.what()).find(bad + ": header " + says), std::string::npos) << e.what();
      }
    }
  }
  // A version 2 file (40-byte samples, no sigma) is still read, without sigmas.
  {
    const std::string v3 = read_file(path);
    uint32_t head_bytes;
    uint64_t nt, ns;
    std::memcpy(&head_bytes, v3.data() + 12, 4);
    std::memcpy(&nt, v3.data() + 16, 8);
    std::memcpy(&ns, v3.data() + 24, 8);
    const size_t samples_at = 32 + head_bytes + 68 * nt;
    std::string v2 = v3.substr(0, samples_at);
    const uint32_t two = 2;
    std::memcpy(v2.data() + 8, &two, 4);
    for (uint64_t k = 0; k < ns; ++k) v2 += v3.substr(samples_at + 44 * k, 40);
    const uint64_t sum = hash_bytes(v2);
    v2.append(reinterpret_cast<const char*>(&sum), 8);
    std::ofstream(dir / "v2.bin", std::ios::binary) << v2;
    const SamplesFile old = read_samples((dir / "v2.bin").string());
    EXPECT_FALSE(old.has_sigma());
    EXPECT_EQ(old.version, 2u);
    EXPECT_TRUE(old.texel(4).sigma.empty());
    EXPECT_EQ(old.texel(4).g[10], g.texel(4).g[10]);
    // Sigma weights need sigmas: the fit names the file and what to do.
    try {
      fit_samples_file((dir / "v2.bin").string(), preset("fast", Method::LM), {.out_dir = (dir / "f2").string(), .progress = false});
      FAIL() << "a version 2 file was fitted with sigma weights";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("v2.bin: is a samples file of version 2"), std::string::npos) << e.what();
    }
  }
  // A negative sigma is refused, naming the texel and sample.
  {
    SamplesFile bad = f;
    bad.samples[bad.texels[1].first + 2].sigma = -1;
    write_samples((dir / "neg.bin").string(), bad);
    try {
      read_samples((dir / "neg.bin").string());
      FAIL();
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("sample 2: sigma"), std::string::npos) << e.what();
    }
  }
  // Truncated.
  std::filesystem::copy_file(path, dir / "t.bin");
  std::filesystem::resize_file(dir / "t.bin", std::filesystem::file_size(path) - 7);
  try {
    read_samples((dir / "t.bin").string());
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("truncated"), std::string::npos) << e.what();
  }
  // One bit flipped in a sample value (still a finite number): the checksum finds it.
  {
    std::string bytes = read_file(path);
    bytes[bytes.size() - 8 - 44 * 5 + 26] ^= 0x01;  // reflectance[1] of the fifth sample from the end
    std::ofstream(dir / "flip.bin", std::ios::binary) << bytes;
    try {
      read_samples((dir / "flip.bin").string());
      FAIL() << "a flipped bit went unnoticed";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("flip.bin: checksum does not match the contents"), std::string::npos) << e.what();
    }
  }
  // NaN in a sample.
  f.samples[f.texels[2].first + 3].rgb[1] = std::nanf("");
  write_samples((dir / "n.bin").string(), f);
  try {
    read_samples((dir / "n.bin").string());
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("sample 3"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("n.bin"), std::string::npos);
  }
  std::ofstream(dir / "junk.bin") << "not a samples file at all, really not";
  EXPECT_THROW(read_samples((dir / "junk.bin").string()), Error);
  EXPECT_THROW(read_samples((dir / "missing.bin").string()), Error);
}

// A fit split into shards, run in any order, then merged by a fit with --resume and no shard,
// equals the fit made in one process: texels.csv row for row but for the seconds column,
// history.csv byte for byte (CIDER: each tile has its own case base, so a tile's result does
// not depend on which process fitted it). A shard never touches the others' files and
// refuses --force; the merge records every shard's time.
TEST(SamplesFile, ShardedFitMergedEqualsTheFitInOneProcess) {
  auto dir = test::temp_dir("shardedfit");
  const SamplesFile f = synthetic_samples_file(4, 3, 2, 0.0, 1);
  const std::string path = (dir / "s.bin").string();
  write_samples(path, f);
  FitSettings fs = preset("fast", Method::CIDER);
  fs.jde.max_generations = 60;
  fs.tile_texels = 2;  // 6 tiles
  auto slurp = [](const std::filesystem::path& p) {
    std::ifstream in(p);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  fit_samples_file(path, fs, {.out_dir = (dir / "one").string(), .progress = false});
  const std::string sharded = (dir / "sharded").string();
  EXPECT_THROW(fit_samples_file(path, fs, {.out_dir = sharded, .force = true, .progress = false, .shard = {0, 3}}),
               Error);
  size_t fitted = 0;
  // Each shard at another kernel level, as on a cluster's mixed nodes (the fits are the same
  // bits on every level): the merge still equals the one-process fit at the default level.
  const std::vector<Isa> levels = runnable_isas();
  const Isa chosen = kernel_isa();
  for (size_t i : {2, 0, 1}) {
    set_kernel_isa(levels[i % levels.size()]);
    const SurfaceFitSummary r = fit_samples_file(path, fs, {.out_dir = sharded, .progress = false, .shard = {i, 3}});
    set_kernel_isa(chosen);
    EXPECT_FALSE(r.merged);
    fitted += r.fitted;
    EXPECT_FALSE(std::filesystem::exists(dir / "sharded" / "texels.csv")) << "a shard does not merge";
    EXPECT_TRUE(std::filesystem::exists(dir / "sharded" / "tiles" / ("shard_" + std::to_string(i) + "_of_3.json")));
  }
  EXPECT_EQ(fitted, f.texels.size());
  // A shard of other settings is refused by name.
  FitSettings other = fs;
  other.jde.max_generations = 61;
  EXPECT_THROW(fit_samples_file(path, other, {.out_dir = sharded, .progress = false, .shard = {0, 3}}), Error);
  const SurfaceFitSummary merged = fit_samples_file(path, fs, {.out_dir = sharded, .resume = true, .progress = false});
  EXPECT_TRUE(merged.merged);
  EXPECT_EQ(merged.fitted, 0u);
  EXPECT_EQ(merged.tiles_done_before, 6u);
  EXPECT_EQ(test::without_seconds(slurp(dir / "one" / "texels.csv")), test::without_seconds(slurp(dir / "sharded" / "texels.csv")));
  EXPECT_EQ(slurp(dir / "one" / "history.csv"), slurp(dir / "sharded" / "history.csv"));
  const SurfaceFit read = read_surface_fit(sharded);
  ASSERT_TRUE(read.info["timings_s"].contains("shards"));
  EXPECT_EQ(read.info["timings_s"]["shards"].size(), 3u);
  EXPECT_GT(read.info["timings_s"]["shards_s"].get<double>(), 0.0);
  // The fit's cost counts the shards' time, not only the merge's.
  EXPECT_GE(read.wall_seconds(), read.info["timings_s"]["shards_s"].get<double>());
  // A shard of a complete fit has nothing to do.
  EXPECT_EQ(fit_samples_file(path, fs, {.out_dir = sharded, .progress = false, .shard = {1, 3}}).fitted, 0u);
  std::filesystem::remove_all(dir);
}

// Shards started at the same moment (a job array) all find no fit.json: one creates it, none
// fails, and the merge is the fit in one process.
TEST(SamplesFile, ShardsStartedTogetherCreateOneFitJson) {
  auto dir = test::temp_dir("shardstogether");
  const SamplesFile f = synthetic_samples_file(4, 2, 1, 0.0, 1);
  const std::string path = (dir / "s.bin").string();
  write_samples(path, f);
  FitSettings fs = preset("fast", Method::LM);
  fs.tile_texels = 1;
  for (int round = 0; round < 5; ++round) {
    const std::string out = (dir / ("round" + std::to_string(round))).string();
    std::vector<std::string> errors(4);
    std::vector<std::thread> shards;
    for (size_t i = 0; i < 4; ++i)
      shards.emplace_back([&, i] {
        try {
          fit_samples_file(path, fs, {.out_dir = out, .progress = false, .shard = {i, 4}});
        } catch (const std::exception& e) {
          errors[i] = e.what();
        }
      });
    for (std::thread& t : shards) t.join();
    for (const std::string& e : errors) EXPECT_EQ(e, "");
    EXPECT_TRUE(fit_samples_file(path, fs, {.out_dir = out, .resume = true, .progress = false}).merged);
    EXPECT_EQ(read_surface_fit(out).texels.size(), f.texels.size());
  }
}

TEST(SamplesFile, SurfaceFitWritesResumesAndRefusesOtherSettings) {
  auto dir = test::temp_dir("surfacefit");
  SamplesFile f;
  SyntheticSurface s = synthetic_surface(4, 2, 2);
  for (const TexelData& t : s.texels) {
    TexelRecord tr;
    tr.id = t.id;
    f.add(tr, to_records(t));
  }
  f.add(TexelRecord{.id = 8}, {});  // a texel without samples (ids 0-7 are the surface's)
  std::string path = (dir / "s.bin").string();
  write_samples(path, f);
  FitSettings fs = preset("fast", Method::CIDER);
  fs.jde.max_generations = 100;
  fs.tile_texels = 3;
  SurfaceFitOptions o{.out_dir = (dir / "fit").string(), .progress = false};
  SurfaceFitSummary a = fit_samples_file(path, fs, o);
  EXPECT_EQ(a.texels, 9u);
  EXPECT_EQ(a.fitted, 8u);
  EXPECT_EQ(a.too_few, 1u);
  std::ifstream csv(dir / "fit" / "texels.csv");
  std::string header, line;
  std::getline(csv, header);
  EXPECT_EQ(header, csv_header(fs.model));
  int rows = 0, too_few = 0;
  while (std::getline(csv, line)) {
    ++rows;
    too_few += line.find("too_few_samples") != std::string::npos;
  }
  EXPECT_EQ(rows, 9);
  EXPECT_EQ(too_few, 1);
  std::ifstream hist(dir / "fit" / "history.csv");
  int hist_rows = 0;
  while (std::getline(hist, line)) ++hist_rows;
  EXPECT_GT(hist_rows, 9);  // header + at least one improvement per fitted texel
  // Interrupted: one tile lost; --resume redoes only that tile, and gives the same rows.
  std::string before;
  {
    std::ifstream in(dir / "fit" / "texels.csv");
    before.assign(std::istreambuf_iterator<char>(in), {});
  }
  std::filesystem::remove(dir / "fit" / "tiles" / "tile_000001.csv");
  EXPECT_THROW(fit_samples_file(path, fs, o), Error);  // no --resume
  o.resume = true;
  SurfaceFitSummary b = fit_samples_file(path, fs, o);
  EXPECT_EQ(b.tiles_done_before, 2u);
  EXPECT_EQ(b.fitted, 3u);
  std::string after;
  {
    std::ifstream in(dir / "fit" / "texels.csv");
    after.assign(std::istreambuf_iterator<char>(in), {});
  }
  // Identical except the per-texel seconds column.
  EXPECT_EQ(test::without_seconds(before), test::without_seconds(after));
  // Each texel's termination and message come back from texels.csv: the fast preset's
  // memetic stop ends DE by its check, the sample-less texel was not run.
  const SurfaceFit read = read_surface_fit((dir / "fit").string());
  ASSERT_EQ(read.texels.size(), 9u);
  for (const TexelFit& t : read.texels) {
    EXPECT_FALSE(t.run.message.empty()) << t.id;
    if (t.status == TexelStatus::TooFewSamples)
      EXPECT_EQ(t.run.termination, opt::Termination::NotRun);
    else
      EXPECT_TRUE(t.run.termination == opt::Termination::StoppedByCheck ||
                  t.run.termination == opt::Termination::Stalled ||
                  t.run.termination == opt::Termination::MaxIterations)
          << opt::to_string(t.run.termination);
  }
  {  // a fit folder of another format version is refused by name, not misread
    const auto manifest = dir / "fit" / "fit.json";
    std::ifstream in(manifest);
    const std::string original((std::istreambuf_iterator<char>(in)), {});
    nlohmann::json j = nlohmann::json::parse(original);
    j["format_version"] = 1;
    std::ofstream(manifest) << j.dump();
    try {
      read_surface_fit((dir / "fit").string());
      ADD_FAILURE() << "expected an error";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("format_version 1"), std::string::npos) << e.what();
    }
    std::ofstream(manifest) << original;
  }
  {  // fit.json counts the texels per termination
    std::ifstream in(dir / "fit" / "fit.json");
    const nlohmann::json j = nlohmann::json::parse(in);
    int total = 0;
    for (const auto& [name, n] : j.at("terminations").items()) {
      EXPECT_NO_THROW(opt::parse_termination(name, "fit.json"));
      total += n.get<int>();
    }
    EXPECT_EQ(total, 9);
    EXPECT_EQ(j["terminations"].value("not_run", 0), 1);
  }
  EXPECT_EQ(opt::parse_termination("stalled", "x"), opt::Termination::Stalled);
  try {
    opt::parse_termination("done", "texels.csv:3");
    ADD_FAILURE() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("texels.csv:3"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("converged"), std::string::npos) << "lists the valid names";
  }
  FitSettings other = fs;
  other.seed = 2;
  EXPECT_THROW(fit_samples_file(path, other, o), Error);
  o.force = true;  // --force replaces it
  EXPECT_EQ(fit_samples_file(path, other, o).tiles_done_before, 0u);
}

// The memetic stop (fast preset: LM polish every 50 generations, stop after five polishes in
// a row without a 1e-6 improvement) against DE run to its own stall, on a noisy synthetic
// surface: the same objective or better on nearly every texel (measured: 23 of 24), at about
// half the evaluations (measured 0.48).
TEST(FitRecovery, MemeticStopKeepsTheObjectiveWithFewerEvaluations) {
  SyntheticSurface s = synthetic_surface(6, 4, 2, 0.01);
  FitSettings memetic = preset("fast", Method::JDE);
  ASSERT_EQ(memetic.polish_every, 50);
  FitSettings plain = memetic;
  plain.polish_every = 0;
  uint64_t e_memetic = 0, e_plain = 0;
  int worse = 0, stopped_by_check = 0;
  for (const TexelData& t : s.texels) {
    TexelFit a = fit_texel(t, memetic, nullptr), b = fit_texel(t, plain, nullptr);
    e_memetic += a.run.evaluations;
    e_plain += b.run.evaluations;
    worse += a.objective > b.objective * (1 + 1e-6);
    stopped_by_check += a.run.termination == opt::Termination::StoppedByCheck;
  }
  EXPECT_GE(stopped_by_check * 4, int(s.texels.size()) * 3);  // the rest stalled first
  EXPECT_LE(worse, 1) << "of " << s.texels.size();
  EXPECT_LT(double(e_memetic), 0.6 * double(e_plain)) << e_memetic << " vs " << e_plain;
  RecordProperty("evaluations_memetic_over_plain", std::to_string(double(e_memetic) / double(e_plain)));
}

// The same numbers on every kernel level the CPU runs (cider/isa.h): each method's texels.csv
// (the seconds column aside) is byte-identical at x86-64, x86-64-v3 and x86-64-v4 — the float
// objective DE and mslm's screening use, the double residuals and Jacobian LM uses, and LM's
// normal equations compute the same bits on every level (KernelLevels.* checks the kernels).
TEST(KernelLevels, EveryMethodFitsTheSameTexelsOnEveryLevel) {
  const std::vector<Isa> levels = runnable_isas();
  if (levels.size() < 2) GTEST_SKIP() << "one kernel level only: nothing to compare";
  const Isa chosen = kernel_isa();
  const auto dir = test::temp_dir("fit_levels");
  const std::string path = (dir / "s.bin").string();
  write_samples(path, synthetic_samples_file(3, 2, 2, 0.02, 7));
  auto slurp = [](const std::filesystem::path& p) {
    std::ifstream in(p);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  for (const std::string method : {"lm", "mslm", "jde", "cider"}) {
    FitSettings fs = preset("fast", parse_method(method));
    fs.model.normals = method == "mslm";
    std::string first;
    for (size_t li = 0; li < levels.size(); ++li) {
      set_kernel_isa(levels[li]);
      const auto out = dir / (method + "-" + to_string(levels[li]));
      fit_samples_file(path, fs, {.out_dir = out.string(), .progress = false});
      const std::string csv = test::without_seconds(slurp(out / "texels.csv"));
      if (li == 0)
        first = csv;
      else
        EXPECT_TRUE(csv == first) << method << " at " << to_string(levels[li]) << " differs from " << to_string(levels[0]);
    }
  }
  set_kernel_isa(chosen);
}
