// Model selection per texel: the folds, the criterion, and the order it picks on synthetic
// texels of known order (0, 1, 2 lobes; the normal tilted or not) at several noise levels.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <array>
#include <map>
#include <numbers>
#include <set>

#include <tbb/task_arena.h>

#include "cider/error.h"
#include "cider/fit/model_selection.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic.h"

using namespace cider;
using namespace cider::fit;

namespace {
constexpr double kPi = std::numbers::pi;
// The noise the order test calls default: 2% relative per observation and channel.
constexpr double kDefaultNoise = 0.02;

LafortuneLobe phong_like(double albedo, double n) {
  const double c = std::pow(albedo * (n + 2) / (2 * kPi), 1.0 / n);
  return {-c, -c, c, n};
}

// The rig's directions at a texel on the object's surface whose normal points at azimuth az
// and elevation el (radians), its tangent horizontal.
std::vector<std::array<double, 6>> rig_directions_facing(double az, double el) {
  const std::array<double, 3> n = {std::sin(az) * std::cos(el), std::sin(el), std::cos(az) * std::cos(el)};
  std::array<double, 3> t = {n[2], 0, -n[0]};
  const double tl = std::hypot(t[0], t[2]);
  t = {t[0] / tl, 0, t[2] / tl};
  return rig_like_directions({0.03 * n[0], 0.05 + 0.03 * n[1], 0.03 * n[2]}, n, t);
}

struct Known {
  TexelData texel;
  int lobes;
  bool tilted;
};

// Whether lobe k of p is seen: at least 5 samples at half its peak or more (a lobe seen by
// one or two samples is not an order the samples support, whatever the truth).
bool well_observed(const Params& p, int k, const TexelData& t) {
  Params one = p;
  one.lobe_count = 1;
  one.lobes[0] = p.lobes[k];
  one.rho_d = Vec3(0.0);
  int seen = 0;
  for (size_t j = 0; j < t.size(); ++j) {
    const double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
    seen += eval_brdf(one, wi, wo)[0] >= 0.5 * Lafortune::lobe_peak(p.lobes[k]);
  }
  return seen >= 5;
}

// Texels of each order and tilt on a spread of surface orientations (as synthetic_surface
// sweeps them), their lobes well observed; `per_kind` of each of the 6 kinds.
std::vector<Known> known_texels(double noise, size_t per_kind, uint64_t seed) {
  std::vector<Known> out;
  std::map<std::pair<int, bool>, size_t> count;
  for (int i = 0; i < 400 && out.size() < 6 * per_kind; ++i) {
    const double u = (i % 20 + 0.5) / 20, v = (i / 20 + 0.5) / 20;
    const double az = 2 * kPi * u, el = (10 + 60 * v) * kPi / 180;
    const auto dirs = rig_directions_facing(az, el);
    const int lobes = i % 3;
    const bool tilted = (i / 3) % 2;
    if (count[{lobes, tilted}] >= per_kind) continue;
    Params p;
    const double w = 0.5 + 0.5 * std::sin(0.7 * i);
    p.rho_d = Vec3(0.45 - 0.1 * w, 0.35, 0.15 + 0.2 * w);
    p.lobe_count = lobes;
    if (lobes == 1) p.lobes[0] = phong_like(0.15 + 0.1 * w, 15 + 30 * w);
    if (lobes == 2) {
      p.lobes[0] = phong_like(0.1, 6 + 4 * w);
      p.lobes[1] = phong_like(0.2, 80 + 80 * w);
    }
    if (tilted) {  // 8 degrees, azimuth varying
      const double phi = 2.4 * i;
      p.normal_a = std::tan(8 * kPi / 180) * std::cos(phi);
      p.normal_b = std::tan(8 * kPi / 180) * std::sin(phi);
    }
    TexelData texel = synthesize(p, dirs, noise, seed, uint64_t(i));
    bool ok = texel.size() >= 100;
    for (int k = 0; k < lobes; ++k) ok = ok && well_observed(p, k, texel);
    if (!ok) continue;
    ++count[{lobes, tilted}];
    out.push_back({std::move(texel), lobes, tilted});
  }
  return out;
}

FitSettings auto_settings(Method method) {
  FitSettings s = preset("fast", method);
  s.model.normals = true;
  s.select_model = true;
  return s;
}

// The share of texels whose chosen model is their true order and tilt; prints the confusions.
double share_right(const std::vector<Known>& texels, const FitSettings& s, const char* label) {
  CaseBases bases(size_t(s.case_capacity));
  size_t right = 0;
  std::map<std::string, size_t> wrong;
  for (const Known& k : texels) {
    const TexelFit f = fit_texel(k.texel, s, bases);
    if (f.lobes == k.lobes && f.normals == k.tilted) {
      ++right;
    } else {
      ++wrong[std::to_string(k.lobes) + (k.tilted ? "t" : "") + "->" + std::to_string(f.lobes) + (f.normals ? "t" : "")];
    }
  }
  std::printf("%s: %zu of %zu right;", label, right, texels.size());
  for (const auto& [what, n] : wrong) std::printf(" %s x%zu", what.c_str(), n);
  std::printf("\n");
  return double(right) / double(texels.size());
}

}  // namespace

TEST(ModelSelection, FoldsPartitionTheSamples) {
  const auto dirs = rig_like_directions({0, 0.05, 0.03}, {0, 0, 1}, {1, 0, 0});
  Params p;
  p.rho_d = Vec3(0.3);
  const TexelData t = synthesize(p, dirs, 0.01, 1, 3);
  const SampleFolds f = SampleFolds::make(t, 5, 11);
  ASSERT_EQ(f.test.size(), 5u);
  std::multiset<double> all, seen;
  for (size_t j = 0; j < t.size(); ++j) all.insert(t.r[j]);
  for (int k = 0; k < 5; ++k) {
    EXPECT_EQ(f.test[k].size() + f.train[k].size(), t.size());
    EXPECT_LE(std::abs(double(f.test[k].size()) - double(t.size()) / 5), 1.0);
    for (double r : f.test[k].r) seen.insert(r);
  }
  EXPECT_EQ(all, seen);  // every sample held out exactly once
  // A fixed permutation per seed; another seed, other folds.
  EXPECT_EQ(SampleFolds::make(t, 5, 11).test[2].r, f.test[2].r);
  EXPECT_NE(SampleFolds::make(t, 5, 12).test[2].r, f.test[2].r);
}

TEST(ModelSelection, ViewFoldsHoldOutWholeViews) {
  const auto dirs = rig_like_directions({0, 0.05, 0.03}, {0, 0, 1}, {1, 0, 0});
  Params p;
  p.rho_d = Vec3(0.3);
  const TexelData t = synthesize(p, dirs, 0.01, 1, 3);
  std::set<std::array<double, 3>> views;
  for (size_t j = 0; j < t.size(); ++j) views.insert({t.wox[j], t.woy[j], t.woz[j]});
  ASSERT_GE(views.size(), 5u);
  const SampleFolds f = SampleFolds::by_view(t, 5, 11);
  ASSERT_EQ(f.test.size(), 5u);
  std::set<std::array<double, 3>> held;
  size_t held_out = 0;
  for (int k = 0; k < 5; ++k) {
    EXPECT_EQ(f.test[k].size() + f.train[k].size(), t.size());
    EXPECT_GT(f.test[k].size(), 0u);
    std::set<std::array<double, 3>> test_views, train_views;
    for (size_t j = 0; j < f.test[k].size(); ++j) test_views.insert({f.test[k].wox[j], f.test[k].woy[j], f.test[k].woz[j]});
    for (size_t j = 0; j < f.train[k].size(); ++j)
      train_views.insert({f.train[k].wox[j], f.train[k].woy[j], f.train[k].woz[j]});
    for (const auto& v : test_views) {
      EXPECT_EQ(train_views.count(v), 0u) << "a view in both halves of fold " << k;
      EXPECT_TRUE(held.insert(v).second) << "a view held out twice";
    }
    held_out += f.test[k].size();
  }
  EXPECT_EQ(held, views);
  EXPECT_EQ(held_out, t.size());
  // A texel seen from one view has no view folds.
  TexelData one;
  for (size_t j = 0; j < t.size(); ++j)
    if (t.wox[j] == t.wox[0] && t.woy[j] == t.woy[0] && t.woz[j] == t.woz[0]) {
      const double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
      const double rgb[3] = {t.r[j], t.g[j], t.b[j]};
      one.add(wi, wo, rgb);
    }
  ASSERT_GT(one.size(), 1u);
  EXPECT_TRUE(SampleFolds::by_view(one, 5, 11).test.empty());
}

TEST(ModelSelection, CriterionComparesSummedHeldOutLoss) {
  EXPECT_TRUE(predicts_better({1, 1, 1}, {2, 2, 2}, 0.02));
  EXPECT_FALSE(predicts_better({1.99, 2, 2}, {2, 2, 2}, 0.02));  // within the margin
  EXPECT_FALSE(predicts_better({3, 1, 1}, {2, 2, 1}, 0.02));
}

// The normal's extra test: an improvement spread over the held-out samples passes, the same
// total improvement carried by two samples does not (paired, one-sided, z standard errors).
TEST(ModelSelection, ANormalMustImproveTheSamplesConsistently) {
  std::vector<double> simple(100, 1.0), spread(100), carried(100, 1.0);
  for (size_t j = 0; j < 100; ++j) spread[j] = j % 3 == 0 ? 0.925 : 0.875;
  carried[10] = carried[60] = -4.0;  // the same summed loss as a uniform 0.9
  ASSERT_TRUE(predicts_better(carried, simple, 0.02));  // both pass the summed criterion
  ASSERT_TRUE(predicts_better(spread, simple, 0.02));
  EXPECT_TRUE(improves_consistently(spread, simple, 2.0));
  // d = 5 on two samples, 0 elsewhere: mean 0.1, standard error 0.0704, 1.42 standard errors.
  EXPECT_FALSE(improves_consistently(carried, simple, 2.0));
  EXPECT_TRUE(improves_consistently(carried, simple, 1.4));
  EXPECT_TRUE(improves_consistently(carried, simple, 0.0));  // 0: the test is off
  EXPECT_FALSE(improves_consistently(simple, simple, 2.0));  // no improvement
  EXPECT_FALSE(improves_consistently({1.0}, {1.0, 2.0}, 2.0));  // not the same samples
}

// A held-out loss is relative: the squared residual over the sample's level (plus the
// folds' floor), so a highlight's samples do not outweigh the rest.
TEST(ModelSelection, HeldOutLossesAreRelativeAndExactForTheTruth) {
  const auto dirs = rig_like_directions({0, 0.05, 0.03}, {0, 0, 1}, {1, 0, 0});
  Params p;
  p.rho_d = Vec3(0.3, 0.2, 0.1);
  p.lobe_count = 1;
  p.lobes[0] = phong_like(0.2, 30);
  const TexelData t = synthesize(p, dirs, 0, 1, 3);
  const SampleFolds f = SampleFolds::make(t, 4, 2);
  ModelSpec m;
  m.lobes = 1;
  std::vector<double> x(size_t(m.dim()));
  pack(m, p, x.data());
  uint64_t evaluations = 0;
  const std::vector<double> exact = held_out_losses(f, m, Bounds{}, x, opt::LmSettings{}, evaluations);
  ASSERT_EQ(exact.size(), t.size());
  EXPECT_GT(evaluations, 0u);
  for (double v : exact) EXPECT_LT(v, 1e-20);  // noise-free truth: every fold predicts exactly
  // rho_d 10% low: each loss is 3 (0.1 rho_d/pi)^2 / level^2 for the diffuse part alone.
  ModelSpec diffuse;
  diffuse.lobes = 0;
  Params q = p;
  q.lobe_count = 0;
  const TexelData flat = synthesize(q, dirs, 0, 1, 3);
  const SampleFolds g = SampleFolds::make(flat, 4, 2);
  q.rho_d *= 0.9;
  std::vector<double> y(size_t(diffuse.dim()));
  pack(diffuse, q, y.data());
  opt::LmSettings none;
  none.max_iterations = 1;
  const std::vector<double> off = held_out_losses(g, diffuse, Bounds{}, y, none, evaluations);
  const double level = (0.3 + 0.2 + 0.1) / (3 * kPi) * (1 + 0.1);  // the level plus the floor (0.1 x median)
  EXPECT_GT(off[0], 0.0);
  EXPECT_LT(off[0], 3 * std::pow(0.1 * 0.3 / kPi / level, 2) * 1.0001);  // LM's one step moves toward the truth
}

TEST(ModelSelection, PicksTheTrueOrder) {
  // Measured on these 48 texels per noise level (CIDER_VERBOSE=1 prints it): 46 right for
  // both methods at every level, the two misses tilted Lambertian texels given a lobe.
  for (const double noise : {0.005, kDefaultNoise, 0.05}) {
    const std::vector<Known> texels = known_texels(noise, 8, 5);
    ASSERT_EQ(texels.size(), 48u);
    char label[64];
    std::snprintf(label, sizeof label, "cider fast+auto, noise %.3f", noise);
    EXPECT_GE(share_right(texels, auto_settings(Method::CIDER), label), 0.95) << label;
    std::snprintf(label, sizeof label, "lm fast+auto, noise %.3f", noise);
    EXPECT_GE(share_right(texels, auto_settings(Method::LM), label), 0.95) << label;
  }
}

// A texel whose footprint holds a crease sees two normals: selection does not offer it the
// normal. Tilted texels that selection gives a normal keep the mesh normal when their data
// record a crease above kCreaseDeg, and still get it for a jump below.
TEST(ModelSelection, NoNormalOfferedAtACrease) {
  const std::vector<Known> texels = known_texels(kDefaultNoise, 2, 5);
  const FitSettings s = auto_settings(Method::LM);
  size_t tested = 0;
  for (const Known& k : texels) {
    if (!k.tilted) continue;
    CaseBases free_bases(40), crease_bases(40), small_bases(40);
    if (!fit_texel(k.texel, s, free_bases).normals) continue;  // not chosen even without a crease
    TexelData at_crease = k.texel;
    at_crease.normal_jump_deg = 2 * kCreaseDeg;
    const TexelFit f = fit_texel(at_crease, s, crease_bases);
    EXPECT_FALSE(f.normals);
    EXPECT_NE(f.run.message.find("no normal offered: a crease of"), std::string::npos) << f.run.message;
    at_crease.normal_jump_deg = 0.5 * kCreaseDeg;
    EXPECT_TRUE(fit_texel(at_crease, s, small_bases).normals);
    ++tested;
  }
  EXPECT_GE(tested, 3u);
}

// What needs little costs little: a Lambertian texel stops after the one-lobe rung (4
// candidates), cheaper than the fixed two-lobe + normal fit; a two-lobe texel tries all 6.
TEST(ModelSelection, CheapModelsFirst) {
  const std::vector<Known> texels = known_texels(kDefaultNoise, 2, 5);
  FitSettings fixed = preset("fast", Method::CIDER);
  fixed.model.normals = true;
  for (const Known& k : texels) {
    if (k.tilted) continue;
    CaseBases bases(40);
    const TexelFit a = fit_texel(k.texel, auto_settings(Method::CIDER), bases);
    const TexelFit b = fit_texel(k.texel, fixed, nullptr);
    EXPECT_EQ(a.lobes, k.lobes);
    if (k.lobes == 0) {
      EXPECT_NE(a.run.message.find("of 4 candidates"), std::string::npos) << a.run.message;
      EXPECT_LT(a.run.evaluations, b.run.evaluations);
    }
    if (k.lobes == 2) {
      EXPECT_NE(a.run.message.find("of 6 candidates"), std::string::npos) << a.run.message;
    }
  }
}

TEST(ModelSelection, MethodGrammarAndSettings) {
  const MethodChoice c = parse_method_choice("cider:fast+auto", "test");
  EXPECT_TRUE(c.select);
  EXPECT_TRUE(c.normals);
  EXPECT_EQ(c.preset, "fast");
  EXPECT_FALSE(parse_method_choice("cider:fast+normals", "test").select);
  EXPECT_THROW(parse_method_choice("cider:fast+normals+auto", "test"), Error);
  FitSettings s = auto_settings(Method::JDE);
  EXPECT_EQ(FitSettings::from_json(s.to_json(), "test").to_json(), s.to_json());
  s.model.family = Family::Microfacet;
  s.model.lobes = 1;
  EXPECT_THROW(s.validate("test"), Error);  // selection among Lafortune models only
  FitSettings z = auto_settings(Method::JDE);
  z.selection_normal_z = -1;
  EXPECT_THROW(z.validate("test"), Error);
  EXPECT_THROW(fit_texel(TexelData{}, auto_settings(Method::LM), nullptr), Error);  // needs CaseBases
}

// A selecting surface fit: texels.csv names each texel's model and reads back with it; the
// result does not depend on the thread count.
TEST(ModelSelection, SurfaceFitRecordsEachTexelsModel) {
  const std::vector<Known> texels = known_texels(kDefaultNoise, 2, 5);
  std::vector<TexelData> data;
  for (const Known& k : texels) data.push_back(k.texel);
  for (size_t i = 0; i < data.size(); ++i) data[i].id = i;
  FitSettings s = auto_settings(Method::LM);
  s.tile_texels = 4;
  const std::vector<TexelFit> a = fit_texels(data, s);
  std::vector<TexelFit> b;
  {
    tbb::task_arena one(1);
    one.execute([&] { b = fit_texels(data, s); });
  }
  ASSERT_EQ(a.size(), data.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].lobes, texels[i].lobes);
    EXPECT_EQ(a[i].normals, texels[i].tilted);
    EXPECT_EQ(a[i].params.lobe_count, a[i].lobes);
    EXPECT_EQ(csv_row(a[i], s.model).substr(0, 60), csv_row(b[i], s.model).substr(0, 60));
    EXPECT_EQ(a[i].objective, b[i].objective);
  }
}

// A very sharp lobe seen by 1-4 samples: LM's screens miss it, one lobe alone can fit worse
// than none, and a fold without those samples extrapolates the lobe wildly at them. The
// selection still must not settle on a poor fit where the fixed two-lobe fit explains the
// samples: a poor choice calls for the next lobe count and for the method's search, and a
// held-out sample's loss is capped (kMaxHeldOutLoss). Noise-free texels, lobes n = 8 and 1500.
TEST(ModelSelection, NoPoorChoiceWhereTwoLobesExplainTheSamples) {
  FitSettings fixed = preset("fast", Method::CIDER);
  FitSettings chooser = auto_settings(Method::CIDER);
  size_t compared = 0, fixed_poor = 0;
  for (int i = 0; i < 120 && compared < 12; ++i) {
    const double az = 2 * kPi * (i % 12 + 0.5) / 12, el = (15 + 50 * (i / 12) / 10.0) * kPi / 180;
    Params p;
    p.rho_d = Vec3(0.3, 0.25, 0.2);
    p.lobe_count = 2;
    p.lobes[0] = phong_like(0.08, 8);
    p.lobes[1] = phong_like(0.3, 1500);
    const TexelData texel = synthesize(p, rig_directions_facing(az, el), 0, 1, uint64_t(i));
    if (!well_observed(p, 0, texel)) continue;
    int sharp_seen = 0;  // samples at half the sharp lobe's peak: a few, not none
    Params sharp = p;
    sharp.lobe_count = 1;
    sharp.lobes[0] = p.lobes[1];
    sharp.rho_d = Vec3(0.0);
    for (size_t j = 0; j < texel.size(); ++j) {
      const double wi[3] = {texel.wix[j], texel.wiy[j], texel.wiz[j]}, wo[3] = {texel.wox[j], texel.woy[j], texel.woz[j]};
      sharp_seen += eval_brdf(sharp, wi, wo)[0] >= 0.5 * Lafortune::lobe_peak(p.lobes[1]);
    }
    if (sharp_seen < 1 || sharp_seen > 4) continue;
    const TexelFit two = fit_texel(texel, fixed, nullptr);
    if (two.status == TexelStatus::PoorFit) {  // (sample weights: the few highlight samples weigh little)
      ++fixed_poor;
      continue;
    }
    CaseBases bases(40);
    const TexelFit chosen = fit_texel(texel, chooser, bases);
    EXPECT_NE(chosen.status, TexelStatus::PoorFit) << "texel " << i << ": " << chosen.run.message;
    ++compared;
  }
  RecordProperty("fixed_two_lobe_poor_fits", int(fixed_poor));
  EXPECT_GE(compared, 5u) << fixed_poor << " texels skipped: the fixed two-lobe fit was poor";
}

// Choosing the model costs nothing in the fit of the model chosen: where the selection picks
// two lobes, its fit is at least as good as the method's fixed two-lobe fit (same seed, no
// case base). DE's search of a candidate is not seeded with the screen's fits: a start better
// than its random population stays the best for generations, and the stall rule then ends
// the search in that start's basin (a simpler fit's very sharp lobe kept where the texel
// needs a broad and a sharp one). Texels of a broad and a sharp lobe (n = 8, 150 .. 1500)
// on a spread of orientations, 2% noise.
TEST(ModelSelection, TheChosenModelIsFittedAsWellAsByItsFixedFit) {
  for (const Method method : {Method::CIDER, Method::JDE}) {
    const FitSettings fixed = preset("fast", method);
    FitSettings chooser = fixed;
    chooser.select_model = true;
    size_t compared = 0, worse = 0;
    for (int i = 0; i < 48; ++i) {
      const double az = 2 * kPi * (i % 12 + 0.5) / 12, el = (15 + 50 * (i / 12) / 4.0) * kPi / 180;
      Params p;
      p.rho_d = Vec3(0.35, 0.3, 0.2);
      p.lobe_count = 2;
      p.lobes[0] = phong_like(0.1, 8);
      p.lobes[1] = phong_like(0.3, 150 * std::pow(10.0, (i % 5) / 4.0));
      const TexelData texel = synthesize(p, rig_directions_facing(az, el), kDefaultNoise, 3, uint64_t(i));
      if (int(texel.size()) < fixed.min_samples) continue;
      CaseBases bases(40);  // empty: the candidates' searches see no cases, as the fixed fit
      const TexelFit chosen = fit_texel(texel, chooser, bases);
      if (chosen.lobes != 2) continue;
      const TexelFit two = fit_texel(texel, fixed, nullptr);
      ++compared;
      if (chosen.objective > two.objective * (1 + 1e-9)) {
        ++worse;
        ADD_FAILURE() << to_string(method) << " texel " << i << ": chose two lobes at objective " << chosen.objective
                      << ", the fixed fit reaches " << two.objective << " (" << chosen.run.message << ")";
      }
    }
    std::printf("%s: %zu texels chose two lobes, %zu fitted worse than the fixed fit\n", to_string(method), compared, worse);
    EXPECT_GE(compared, 12u);
  }
}
