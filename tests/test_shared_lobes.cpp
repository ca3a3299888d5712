// Shared lobes (docs/fitting.md, "Shared lobes"): on synthetic rig-like surfaces of known
// parameters where the rig's directions miss the sharp lobe at some texels, those texels take
// the lobe from texels of the same glaze that saw it. Where the glaze blends smoothly across
// the surface their BRDF error over all directions falls; across a sharp boundary between two
// glazes each side keeps its own lobe; texels that saw their lobes are not touched.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <numbers>
#include <sstream>

#include "cider/error.h"
#include "cider/fit/shared_lobes.h"
#include "cider/fit/surface.h"
#include "cider/files.h"
#include "cider/fit/samples_file.h"
#include "cider/fit/synthetic.h"
#include "test_util.h"

using namespace cider;
using namespace cider::fit;

namespace {
constexpr double kPi = std::numbers::pi;

// An nx x ny grid (as synthetic_surface: normals sweep azimuth 0..360 deg and elevation
// 10..70 deg), the glaze blend w(u, v) given, 1% noise.
SyntheticSurface surface_of(int nx, int ny, const std::function<Params(double, double)>& truth_at) {
  SyntheticSurface s;
  for (int y = 0; y < ny; ++y)
    for (int x = 0; x < nx; ++x) {
      const double u = (x + 0.5) / nx, v = (y + 0.5) / ny;
      const double az = 2 * kPi * u, el = (10 + 60 * v) * kPi / 180;
      const std::array<double, 3> n = {std::sin(az) * std::cos(el), std::sin(el), std::cos(az) * std::cos(el)};
      std::array<double, 3> t = {n[2], 0, -n[0]};
      const double tl = std::hypot(t[0], t[2]);
      t = {t[0] / tl, 0, t[2] / tl};
      const Params truth = truth_at(u, v);
      const uint64_t id = uint64_t(y) * uint64_t(nx) + uint64_t(x);
      s.texels.push_back(synthesize(truth, rig_like_directions({0.03 * n[0], 0.05 + 0.03 * n[1], 0.03 * n[2]}, n, t), 0.01, 7, id));
      s.truth.push_back(truth);
    }
  return s;
}
SyntheticSurface surface(int nx, int ny, const std::function<double(double, double)>& blend) {
  return surface_of(nx, ny, [&](double u, double v) { return ceramic_truth(blend(u, v)); });
}

// The truth's sharp lobe (the second of ceramic_truth) reached less than a tenth of its peak.
bool sharp_unseen(const SyntheticSurface& s, size_t i) {
  Params sharp = s.truth[i];
  sharp.lobe_count = 1;
  sharp.lobes[0] = s.truth[i].lobes[1];
  return lobe_coverage(sharp, s.texels[i])[0] < kUnseenLobe;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? NAN : v[v.size() / 2];
}

struct Compared {
  std::vector<double> before, after;  // all-direction BRDF error of the texels whose sharp lobe was unseen
  size_t unseen = 0, changed_seen = 0;
};

Compared fit_with_and_without(const SyntheticSurface& s) {
  FitSettings plain = preset("fast", Method::CIDER), share = plain;
  share.share_lobes = true;
  const std::vector<TexelFit> a = fit_texels(s.texels, plain), b = fit_texels(s.texels, share);
  Compared c;
  for (size_t i = 0; i < s.texels.size(); ++i) {
    if (sharp_unseen(s, i)) {
      ++c.unseen;
      c.before.push_back(brdf_error(a[i].params, s.truth[i]).relative);
      c.after.push_back(brdf_error(b[i].params, s.truth[i]).relative);
    } else if (a[i].objective != b[i].objective || a[i].params.lobes[1].n != b[i].params.lobes[1].n) {
      const std::vector<double> cov = lobe_coverage(a[i].params, s.texels[i]);
      // A texel that saw its lobes (by its own fit) is never a receiver.
      if (*std::min_element(cov.begin(), cov.end()) >= kShareCoverage) ++c.changed_seen;
    }
  }
  return c;
}

}  // namespace

TEST(SharedLobes, SmoothBlendUnseenLobesComeFromTheSameGlaze) {
  const SyntheticSurface s = surface(12, 8, [](double u, double v) { return 0.5 + 0.5 * std::sin(2 * kPi * u) * std::sin(kPi * v); });
  const Compared c = fit_with_and_without(s);
  ASSERT_GE(c.unseen, 8u) << "the rig's directions should miss the sharp lobe at some texels";
  RecordProperty("unseen_texels", int(c.unseen));
  RecordProperty("brdf_error_all_dirs_median_before", std::to_string(median(c.before)));
  RecordProperty("brdf_error_all_dirs_median_after", std::to_string(median(c.after)));
  EXPECT_LT(median(c.after), 0.5 * median(c.before)) << "before " << median(c.before) << ", after " << median(c.after);
  EXPECT_EQ(c.changed_seen, 0u);
}

TEST(SharedLobes, SharpBoundaryKeepsEachGlazesLobe) {
  // Celadon (w = 0: sharp lobe n = 300) on the left, iron brown (w = 1: n = 150) on the right.
  const SyntheticSurface s = surface(12, 8, [](double u, double) { return u < 0.5 ? 0.0 : 1.0; });
  FitSettings share = preset("fast", Method::CIDER);
  share.share_lobes = true;
  const std::vector<TexelFit> fits = fit_texels(s.texels, share);
  size_t checked = 0;
  std::vector<double> errors;
  for (size_t i = 0; i < s.texels.size(); ++i) {
    if (!sharp_unseen(s, i) || fits[i].run.message.find("shared") == std::string::npos) continue;
    const Params& p = fits[i].params;
    const double n_sharp = std::max(p.lobes[0].n, p.lobes[1].n), n_true = s.truth[i].lobes[1].n;
    // The other glaze's lobe is a factor 2 off in n; its own within 30%.
    EXPECT_LT(std::abs(std::log(n_sharp / n_true)), std::log(1.3)) << "texel " << i << " n " << n_sharp << " truth " << n_true;
    errors.push_back(brdf_error(p, s.truth[i]).relative);
    ++checked;
  }
  ASSERT_GE(checked, 6u);
  RecordProperty("shared_texels", int(checked));
  RecordProperty("brdf_error_all_dirs_median", std::to_string(median(errors)));
  EXPECT_LT(median(errors), 0.2);
}

// Two glazes of one colour: rho_d cannot tell their texels apart, so donors near in rho_d
// come from both sides. Each receiver must still get its own glaze's sharp lobe: the donors
// whose lobes predict its own samples are its glaze's.
TEST(SharedLobes, SameColourBoundaryKeepsEachGlazesLobe) {
  // Celadon's lobes on the left, iron brown's (a broad lobe of n = 8, a sharp one of n = 150)
  // on the right, all in celadon's colour.
  const SyntheticSurface s = surface_of(12, 8, [](double u, double) {
    Params p = ceramic_truth(u < 0.5 ? 0.0 : 1.0);
    p.rho_d = ceramic_truth(0.0).rho_d;
    return p;
  });
  FitSettings share = preset("fast", Method::CIDER);
  share.share_lobes = true;
  const std::vector<TexelFit> fits = fit_texels(s.texels, share);
  size_t checked = 0, wrong = 0;
  for (size_t i = 0; i < s.texels.size(); ++i) {
    if (!sharp_unseen(s, i) || fits[i].run.message.find("shared") == std::string::npos) continue;
    const Params& p = fits[i].params;
    const double n_sharp = std::max(p.lobes[0].n, p.lobes[1].n), n_true = s.truth[i].lobes[1].n;
    // The other glaze's lobe is a factor 2 off in n; its own within 30%.
    const bool right = std::abs(std::log(n_sharp / n_true)) < std::log(1.3);
    wrong += !right;
    EXPECT_TRUE(right) << "texel " << i << " n " << n_sharp << " truth " << n_true << ": " << fits[i].run.message;
    ++checked;
  }
  ASSERT_GE(checked, 6u);
  RecordProperty("shared_texels", int(checked));
  RecordProperty("wrong_glaze", int(wrong));
}

// A receiver whose own lobe is broad and weak (a fit that explained a texel that saw neither
// of the glaze's lobes with rho_d and a faint n = 1 lobe) sees that lobe by construction:
// broad lobes reach half their peak everywhere. It still takes the glaze's lobes wherever its
// samples do not reach them; before, it kept the faint lobe in the broad lobe's place.
TEST(SharedLobes, AFaintBroadLobeIsReplacedWhereTheGlazesLobeIsUnseen) {
  const SyntheticSurface s = surface(12, 8, [](double, double) { return 0.0; });
  FitSettings share = preset("fast", Method::CIDER);
  share.share_lobes = true;
  std::vector<TexelFit> fits(s.texels.size());
  std::vector<size_t> receivers;
  for (size_t i = 0; i < s.texels.size(); ++i) {
    TexelFit& f = fits[i];
    f.id = s.texels[i].id;
    f.samples = s.texels[i].size();
    f.params = s.truth[i];
    f.lobes = 2;
    const std::vector<double> cov = lobe_coverage(s.truth[i], s.texels[i]);
    if (cov[0] >= kShareCoverage && cov[1] >= kShareCoverage) {
      f.status = TexelStatus::Ok;  // a donor: the truth, both lobes seen
    } else if (cov[0] < kShareCoverage && cov[1] < kShareCoverage) {
      f.status = TexelStatus::Ok;  // both of the glaze's lobes unseen: a faint broad lobe instead
      f.lobes = f.params.lobe_count = 1;
      f.params.lobes[0] = {-0.05, -0.05, 0.05, 1.0};
      ASSERT_GE(lobe_coverage(f.params, s.texels[i])[0], kShareCoverage) << "the faint lobe is seen";
      receivers.push_back(i);
    } else {
      f.status = TexelStatus::TooFewSamples;  // left out of the pass
    }
  }
  ASSERT_GE(receivers.size(), 3u) << "the rig's directions should miss both lobes at some texels";
  const ShareSummary sum = share_lobes(s.texels, fits, share);
  EXPECT_EQ(sum.changed.size(), receivers.size());
  for (size_t i : receivers) {
    EXPECT_EQ(fits[i].lobes, 2) << "texel " << i;
    // Both lobes are the donors' (the truth's) and rho_d is refitted: the BRDF is the truth's.
    EXPECT_LT(brdf_error(fits[i].params, s.truth[i]).relative, 0.02) << "texel " << i << ": " << fits[i].run.message;
  }
  RecordProperty("receivers", int(receivers.size()));
}

TEST(SharedLobes, SettingsRoundTripAndAreChecked) {
  FitSettings s = preset("fast", Method::CIDER);
  s.share_lobes = true;
  s.share_neighbours = 5;
  const FitSettings back = FitSettings::from_json(s.to_json(), "test");
  EXPECT_TRUE(back.share_lobes);
  EXPECT_EQ(back.share_neighbours, 5);
  EXPECT_TRUE(parse_method_choice("cider:fast+share", "test").share);
  EXPECT_TRUE(parse_method_choice("cider:fast+auto+share", "test").select);
  s.share_neighbours = 0;
  EXPECT_THROW(s.validate("test"), Error);
  FitSettings m = preset("fast", Method::CIDER);
  m.share_lobes = true;
  m.model.family = Family::Microfacet;
  m.model.lobes = 1;
  EXPECT_THROW(m.validate("test"), Error);
}

// A fit with shared lobes made from another fit's per-texel tiles (what `cider run` does for
// X+share beside X) is the fit made from scratch, row for row (the seconds column aside: the
// copied rows keep the source's timings); a source of other settings or an unfinished one is
// an error naming it.
TEST(SharedLobes, FromAnotherFitsTilesIsTheFitFromScratch) {
  const auto dir = test::temp_dir("share_tiles");
  const std::string samples = (dir / "s.bin").string();
  {  // the smooth blend's surface, where the rig misses some texels' sharp lobe
    const SyntheticSurface surf = surface(12, 8, [](double u, double) { return u; });
    SamplesFile f;
    for (size_t i = 0; i < surf.texels.size(); ++i) {
      const TexelData& t = surf.texels[i];
      TexelRecord r;
      r.id = i;
      r.surface_id = 0;
      std::vector<SampleRecord> recs;
      for (size_t j = 0; j < t.size(); ++j)
        recs.push_back({{float(t.wix[j]), float(t.wiy[j]), float(t.wiz[j])},
                        {float(t.wox[j]), float(t.woy[j]), float(t.woz[j])},
                        {float(t.r[j]), float(t.g[j]), float(t.b[j])},
                        uint32_t(j),
                        float(0.01 * (t.r[j] + t.g[j] + t.b[j]) / 3)});
      f.add(r, recs);
    }
    write_samples(samples, f);
  }
  FitSettings plain = preset("fast", Method::LM), share = plain;
  share.share_lobes = true;
  const auto out = [&](const char* name) { return (dir / name).string(); };
  fit_samples_file(samples, plain, {.out_dir = out("plain"), .progress = false});
  fit_samples_file(samples, share, {.out_dir = out("scratch"), .progress = false});
  const SurfaceFitSummary copied =
      fit_samples_file(samples, share, {.out_dir = out("copied"), .progress = false, .tiles_from = out("plain")});
  EXPECT_EQ(copied.tiles_done_before, (96u + 63) / 64);
  const std::string scratch = test::without_seconds(read_file(out("scratch") + "/texels.csv"));
  EXPECT_EQ(std::count(scratch.begin(), scratch.end(), '\n'), 97);
  EXPECT_EQ(scratch, test::without_seconds(read_file(out("copied") + "/texels.csv")));
  const SurfaceFit made = read_surface_fit(out("copied"));
  EXPECT_GT(made.info.value("sharing", nlohmann::json::object()).value("shared", 0), 0) << "nothing was shared";
  // The copied fit's wall time is counted: this run's and the source's.
  const double source_wall = read_surface_fit(out("plain")).wall_seconds();
  EXPECT_EQ(made.info["timings_s"].value("tiles_from_s", -1.0), source_wall);
  EXPECT_DOUBLE_EQ(made.wall_seconds(), made.info["timings_s"].value("total", 0.0) + source_wall);

  FitSettings other = share;
  other.model.lobes = 1;
  try {
    fit_samples_file(samples, other, {.out_dir = out("other"), .progress = false, .tiles_from = out("plain")});
    ADD_FAILURE() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("differ in more than sharing"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("plain"), std::string::npos) << e.what();
  }
  EXPECT_THROW(
      fit_samples_file(samples, share, {.out_dir = out("none"), .progress = false, .tiles_from = out("missing")}), Error);
}
