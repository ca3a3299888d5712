// Evaluation, reports and the pipeline: metrics against hand-computed values, the texel
// lookup, and the whole pipeline end to end on a tiny in-family scene (noise-free: the
// re-render with the true reflectance must reproduce the capture exactly, CIDER's must come
// close), with re-runs that do no work and an interrupted fit that resumes.
#include <gtest/gtest.h>
#include <set>
#include <OpenImageIO/imageio.h>

#include <cmath>
#include <tuple>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <tbb/global_control.h>

#include "cider/error.h"
#include "cider/eval/evaluate.h"
#include "cider/eval/metrics.h"
#include "cider/eval/pipeline.h"
#include "cider/eval/report.h"
#include "cider/eval/sweep.h"
#include "cider/resample.h"
#include "cider/eval/texel_map.h"
#include "cider/fit/model.h"
#include "cider/fit/surface.h"
#include "test_util.h"

using namespace cider;
using namespace cider::eval;
using nlohmann::json;
namespace fs = std::filesystem;

TEST(Metrics, PsnrOfHandComputedValues) {
  ToneConvention t;  // peak 1
  ImageError e;
  e.add(0.5, 0.5, t);
  e.add(0.25, 0.75, t);  // squared error 0.25
  EXPECT_DOUBLE_EQ(e.mse(), 0.125);
  EXPECT_NEAR(e.psnr_db(), 10 * std::log10(8.0), 1e-12);  // 9.0309 dB
  // Linear relative RMSE: sqrt(0.25 / (0.25 + 0.5625)).
  EXPECT_NEAR(e.relative_rmse_linear(), std::sqrt(0.25 / 0.8125), 1e-12);
  // Values above the peak clip: 3 and 1.5 both read 1.
  ImageError c;
  c.add(3.0, 1.5, t);
  EXPECT_EQ(c.sse, 0.0);
  EXPECT_TRUE(std::isinf(c.psnr_db()));
  EXPECT_TRUE(std::isnan(ImageError{}.psnr_db()));  // nothing compared
  // The rig convention: a white diffuser facing a 0.36 W/sr lamp at 0.6 m radiates
  // 0.36 / (pi 0.36) = 1/pi; at white level 0.5 the peak is 2/pi.
  ToneConvention r = ToneConvention::for_rig(0.36, 0.6, 0.5);
  EXPECT_NEAR(r.peak_radiance, 2 / test::kPi, 1e-15);
  EXPECT_NEAR(r.tone(1 / test::kPi), 0.5, 1e-15);
}

TEST(Metrics, DistributionsAndAngles) {
  Distribution d = Distribution::of({3, 1, 2, 4, 10});
  EXPECT_EQ(d.count, 5u);
  EXPECT_DOUBLE_EQ(d.mean, 4.0);
  EXPECT_DOUBLE_EQ(d.median, 3.0);
  EXPECT_NEAR(d.p90, 7.6, 1e-12);  // 4 + 0.6 (10 - 4): linear between order statistics
  EXPECT_DOUBLE_EQ(d.max, 10.0);
  EXPECT_THROW(Distribution::of({1.0, NAN}), std::invalid_argument);
  EXPECT_NEAR(angle_deg({1, 0, 0}, {0, 1, 0}), 90.0, 1e-12);
  const double a = 1e-7;  // acos(dot) would lose this entirely
  EXPECT_NEAR(angle_deg({0, 0, 1}, {std::sin(a), 0, std::cos(a)}), a * 180 / test::kPi, 1e-15);
}

TEST(Metrics, BrdfErrorOfAKnownDifference) {
  fit::Params truth, fitted;
  truth.rho_d = {0.5, 0.5, 0.5};
  fitted.rho_d = {0.6, 0.6, 0.6};  // f differs by 0.1 / pi at every direction pair
  fit::BrdfError e = fit::brdf_error(fitted, truth);
  EXPECT_NEAR(e.rms, 0.1 / test::kPi, 1e-12);
  EXPECT_NEAR(e.relative, 0.2, 1e-12);
  EXPECT_EQ(fit::brdf_error(truth, truth).rms, 0.0);
}

TEST(TexelMap, NearestTexelOfTheSameSideAndSurface) {
  fit::SamplesFile f;
  auto add = [&](Vec3 p, Vec3 n, int surface) {
    fit::TexelRecord r;
    r.id = f.texels.size();
    r.surface_id = surface;
    for (int c = 0; c < 3; ++c) {
      r.position[c] = float(p[c]);
      r.normal[c] = float(n[c]);
    }
    r.tangent[0] = 1, r.tangent[1] = 0, r.tangent[2] = 0;
    if (std::abs(n.x) > 0.9) r.tangent[0] = 0, r.tangent[1] = 1;
    f.add(r, {});
  };
  // A 1 mm grid on the top of a thin plate, one texel under it facing down, one on another surface.
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) add({i * 1e-3, 0, j * 1e-3}, {0, 1, 0}, 0);
  add({2e-3, -2e-4, 2e-3}, {0, -1, 0}, 0);  // 25
  add({2e-3, 0, 2e-3}, {0, 1, 0}, 1);       // 26
  TexelMap map(f, std::vector<TexelShading>(f.texels.size()));
  EXPECT_EQ(map.lookup(0, {1.1e-3, 0, 3.2e-3}, {0, 1, 0}), 1 * 5 + 3);
  EXPECT_EQ(map.lookup(0, {2e-3, -2e-4, 2e-3}, {0, -1, 0}), 25);  // the underside
  EXPECT_EQ(map.lookup(0, {2.1e-3, 0, 2e-3}, {0, 1, 0}), 12);     // not the underside texel
  EXPECT_EQ(map.lookup(1, {0, 0, 0}, {0, 1, 0}), 26);             // only its own surface
  EXPECT_EQ(map.lookup(0, {0.5, 0, 0}, {0, 1, 0}), -1);           // nowhere near a texel
}

namespace {

// Lambert + one broad lobe, constant: in-family, and smooth across any pixel footprint.
json tiny_material() {
  double c = std::pow(0.3 * 7 / (2 * test::kPi), 1.0 / 5);
  return {{"rho_d", {0.55, 0.35, 0.2}}, {"lobes", {{{"C", {-c, -c, c}}, {"n", 5.0}}}}};
}

struct Tiny {
  fs::path dir;
  std::string scene, rig;
};

const Tiny& tiny() {
  static Tiny t = [] {
    Tiny x;
    x.dir = test::temp_dir("eval");
    Mesh ball = test::uv_sphere_mesh({0, 0.05, 0}, 0.03, 48, 96);
    x.scene = (x.dir / "ball.gltf").string();
    test::write_gltf(x.scene, {ball}, {tiny_material()});
    json j = test::small_rig_json();  // cameras true: no calibration session needed
    x.rig = (x.dir / "rig.json").string();
    std::ofstream(x.rig) << j.dump(2);
    return x;
  }();
  return t;
}

PipelineOptions tiny_options(const std::string& out) {
  PipelineOptions o;
  o.scene = tiny().scene;
  o.rig = tiny().rig;
  o.out_dir = out;
  o.methods = {MethodSpec::parse("cider:fast")};
  o.cameras = "true";
  o.atlas = 8;
  o.tile_texels = 16;  // several tiles, so that an interrupted fit has some to keep
  o.progress = false;
  return o;
}

std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

}  // namespace

TEST(Pipeline, MethodSpecs) {
  MethodSpec m = MethodSpec::parse("cider:fast+normals");
  EXPECT_EQ(m.method, fit::Method::CIDER);
  EXPECT_EQ(m.preset, "fast");
  EXPECT_TRUE(m.normals);
  EXPECT_EQ(m.folder(), "cider-fast+normals");
  EXPECT_EQ(MethodSpec::parse("lm").preset, "");
  EXPECT_THROW(MethodSpec::parse("simplex"), Error);
  EXPECT_THROW(MethodSpec::parse("jde:quick"), Error);
}

TEST(Pipeline, EndToEndOnATinyInFamilyScene) {
  const fs::path out = tiny().dir / "run";
  PipelineResult r = run_pipeline(tiny_options(out.string()));
  for (const StageRun& s : r.stages) EXPECT_TRUE(s.ran) << s.stage;

  // Every report file exists and parses.
  for (const char* f : {"report.json", "eval-cider-fast/eval.json", "fit-cider-fast/fit.json", "pipeline.json"}) {
    json j = json::parse(std::ifstream(out / f), nullptr, false);
    EXPECT_FALSE(j.is_discarded()) << f;
  }
  EXPECT_TRUE(fs::exists(out / "report.md"));
  EXPECT_TRUE(fs::exists(out / "eval-cider-fast" / "texel_errors.csv"));
  const json& plots = r.report["plots"];
  if (plots.empty()) {
    std::fprintf(stderr, "note: no plots (python3-matplotlib missing)\n");
  } else {
    for (const auto& p : plots) EXPECT_TRUE(fs::exists(out / p.get<std::string>())) << p;
  }

  const json ev = json::parse(std::ifstream(out / "eval-cider-fast" / "eval.json"));
  const json& s = ev["summary"];
  // The capture is noise-free and the material constant, so the true reflectance at the
  // texels is the scene's: the re-render reproduces the captured pixels (same cameras, lamps
  // and random streams). Most views match exactly (infinite PSNR, written as null); a few
  // differ at a handful of pixels (about 65 dB: samples landing on unfitted texels at the
  // edge of the fitted region, see docs/evaluation.md),
  // so the check is 60 dB: a one-pixel camera slip or a wrong lamp would give < 30 dB.
  auto at_least = [](const json& v, double db) { return v.is_null() || v.get<double>() >= db; };
  EXPECT_TRUE(at_least(s["psnr_train_truth_at_texels_db"], 60.0)) << s;
  EXPECT_TRUE(at_least(s["psnr_heldout_truth_at_texels_db"], 60.0)) << s;
  int exact = 0;
  for (const json& v : ev["per_view"]) exact += v["psnr_truth_at_texels_db"].is_null();
  EXPECT_GE(exact, 1);
  // Texels near the poles see too few captures of this small rig: most pixels are scored.
  EXPECT_GT(ev["pixels"]["scored_fraction"].get<double>(), 0.5);
  EXPECT_GT(ev["psnr"]["heldout"]["images"].get<int>(), 0);
  // CIDER on noise-free in-family data: above 40 dB on the training views; BRDF error at
  // the observed directions below 2% (resampling reads bilinear pixels of a curved surface,
  // so the samples carry a small footprint error), rho_d within 0.01.
  EXPECT_GT(s["psnr_train_db"].get<double>(), 40.0);
  EXPECT_GT(s["psnr_heldout_db"].get<double>(), 35.0);
  EXPECT_LT(s["brdf_relative_rmse_observed"].get<double>(), 0.02);
  EXPECT_LT(ev["truth"]["rho_d_abs_error"]["median"].get<double>(), 0.01);
  std::fprintf(stderr, "tiny scene: PSNR train %.2f dB, held-out %.2f dB, BRDF rel. error observed %.4g, all %.4g\n",
               s["psnr_train_db"].get<double>(), s["psnr_heldout_db"].get<double>(),
               s["brdf_relative_rmse_observed"].get<double>(), s["brdf_relative_rmse"].get<double>());

  // Re-running a finished folder does no work: every stage is up to date, no file changes.
  const auto t_eval = fs::last_write_time(out / "eval-cider-fast" / "eval.json");
  const auto t_fit = fs::last_write_time(out / "fit-cider-fast" / "texels.csv");
  const auto t_cap = fs::last_write_time(out / "capture" / "manifest.json");
  PipelineResult again = run_pipeline(tiny_options(out.string()));
  for (const StageRun& st : again.stages) EXPECT_FALSE(st.ran) << st.stage;
  EXPECT_EQ(fs::last_write_time(out / "eval-cider-fast" / "eval.json"), t_eval);
  EXPECT_EQ(fs::last_write_time(out / "fit-cider-fast" / "texels.csv"), t_fit);
  EXPECT_EQ(fs::last_write_time(out / "capture" / "manifest.json"), t_cap);

  // An interrupted fit (finished tiles on disk, the stage not recorded, no merged output)
  // resumes: only the missing tiles are fitted, and the result is the same, byte for byte.
  const std::string texels_before = slurp(out / "fit-cider-fast" / "texels.csv");
  json state = json::parse(std::ifstream(out / "pipeline.json"));
  const std::string fit_key = "fit fit-cider-fast";  // keys name outputs relative to the run folder
  ASSERT_TRUE(state["stages"].contains(fit_key));
  state["stages"].erase(fit_key);
  std::ofstream(out / "pipeline.json") << state.dump(2);
  fs::remove(out / "fit-cider-fast" / "texels.csv");
  std::vector<fs::path> tiles;
  for (const auto& e : fs::directory_iterator(out / "fit-cider-fast" / "tiles"))
    if (e.path().extension() == ".csv") tiles.push_back(e.path());
  std::sort(tiles.begin(), tiles.end());
  ASSERT_GE(tiles.size(), 2u);
  fs::remove(tiles.back());
  PipelineResult resumed = run_pipeline(tiny_options(out.string()));
  bool fit_ran = false;
  for (const StageRun& st : resumed.stages)
    if (st.stage == "fit cider:fast") {
      fit_ran = st.ran;
      EXPECT_NE(st.note.find("tiles resumed"), std::string::npos) << st.note;
    }
  EXPECT_TRUE(fit_ran);
  EXPECT_EQ(slurp(out / "fit-cider-fast" / "texels.csv"), texels_before);
}

// Every sharded stage of the pipeline (render views, fit tiles, eval views), merged, gives the
// files of the run in one process; a shard whose earlier stages are unfinished is refused.
TEST(Pipeline, ShardedStagesMergedEqualTheRunInOneProcess) {
  auto options = [](const fs::path& out) {
    PipelineOptions o = tiny_options(out.string());
    o.methods = {MethodSpec::parse("lm")};
    o.plots = false;
    return o;
  };
  // Names of one length: the samples file records its capture's path.
  const fs::path whole = tiny().dir / "run_whole", sharded = tiny().dir / "run_shard";
  run_pipeline(options(whole));
  auto run = [&](const std::string& until, Shard shard) {
    PipelineOptions o = options(sharded);
    o.until = until;
    o.shard = shard;
    return run_pipeline(o);
  };
  EXPECT_THROW(run("fit", {0, 2}), Error);  // nothing rendered yet
  EXPECT_THROW(run("resample", {0, 2}), Error);  // not a sharded stage
  for (size_t i : {1, 0}) run("render", {i, 2});
  EXPECT_FALSE(fs::exists(sharded / "capture" / "manifest.json"));
  EXPECT_THROW(run("fit", {0, 2}), Error);  // the render is not merged, nothing resampled
  run("resample", {});
  for (size_t i : {0, 1}) run("fit", {i, 2});
  EXPECT_FALSE(fs::exists(sharded / "fit-lm" / "texels.csv"));
  EXPECT_THROW(run("eval", {0, 3}), Error);  // the fit is not merged
  run("fit", {});
  for (size_t i : {2, 0, 1}) run("eval", {i, 3});
  EXPECT_FALSE(fs::exists(sharded / "eval-lm" / "eval.json"));
  const PipelineResult merged = run("report", {});
  for (const StageRun& st : merged.stages) {
    if (st.stage != "eval lm" && st.stage != "report") {
      EXPECT_FALSE(st.ran) << st.stage << " was recorded already";
    }
  }

  auto a = test::folder_contents(whole / "capture"), b = test::folder_contents(sharded / "capture", {"shards"});
  ASSERT_EQ(a.size(), b.size());
  for (const auto& [name, bytes] : a) {
    if (name != "manifest.json") {
      EXPECT_TRUE(bytes == b[name]) << name;
    }
  }
  std::string samples = slurp(whole / "samples.bin"), samples_merged = slurp(sharded / "samples.bin");
  for (size_t at; (at = samples.find("run_whole")) != std::string::npos;) samples.replace(at, 9, "run_shard");
  ASSERT_EQ(samples.size(), samples_merged.size());
  EXPECT_TRUE(samples.substr(0, samples.size() - 8) == samples_merged.substr(0, samples.size() - 8));  // but the checksum
  EXPECT_EQ(test::without_seconds(slurp(whole / "fit-lm" / "texels.csv")),
            test::without_seconds(slurp(sharded / "fit-lm" / "texels.csv")));
  for (const char* f : {"texel_errors.csv", "views/train_captured.npy", "views/train_rendered.npy",
                        "views/heldout_rendered.npy", "views/heldout_mask.npy"})
    EXPECT_TRUE(slurp(whole / "eval-lm" / f) == slurp(sharded / "eval-lm" / f)) << f;
  const json ea = json::parse(slurp(whole / "eval-lm" / "eval.json")), eb = json::parse(slurp(sharded / "eval-lm" / "eval.json"));
  EXPECT_EQ(eb["timings_s"]["shards"].size(), 3u);
  for (const char* k : {"psnr", "psnr_reachable", "pixels", "per_view", "comparisons", "truth"})
    EXPECT_TRUE(ea[k] == eb[k]) << k << ": " << json::diff(ea[k], eb[k]).dump();
}

TEST(Eval, RefusesAFitOfOtherSamples) {
  const fs::path out = tiny().dir / "run";
  if (!fs::exists(out / "fit-cider-fast" / "fit.json")) run_pipeline(tiny_options(out.string()));  // own process under ctest
  // A samples file with one texel fewer: the fit's config hash no longer matches.
  fit::SamplesFile f = fit::read_samples((out / "samples.bin").string());
  f.texels.pop_back();
  const std::string other = (tiny().dir / "other.bin").string();
  fit::SamplesFile g;
  g.header = f.header;
  for (size_t i = 0; i < f.texels.size(); ++i) {
    std::vector<fit::SampleRecord> s(f.samples.begin() + long(f.texels[i].first),
                                     f.samples.begin() + long(f.texels[i].first + f.texels[i].count));
    g.add(f.texels[i], s);
  }
  fit::write_samples(other, g);
  EvalOptions o;
  o.out_dir = (tiny().dir / "eval-other").string();
  o.samples = other;
  o.progress = false;
  try {
    evaluate_fit((out / "capture").string(), (out / "fit-cider-fast").string(), o);
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("config hash"), std::string::npos) << e.what();
  }
  // A fit folder without a fit.
  EXPECT_THROW(fit::read_surface_fit((tiny().dir / "nowhere").string()), Error);
}

TEST(Eval, MalformedTexelsCsvNamesTheLine) {
  const fs::path out = tiny().dir / "run";
  if (!fs::exists(out / "fit-cider-fast" / "fit.json")) run_pipeline(tiny_options(out.string()));  // own process under ctest
  const fs::path bad = tiny().dir / "badfit";
  fs::remove_all(bad);
  fs::create_directories(bad);
  fs::copy_file(out / "fit-cider-fast" / "fit.json", bad / "fit.json");
  std::string csv = slurp(out / "fit-cider-fast" / "texels.csv");
  size_t second = csv.find('\n', csv.find('\n') + 1);  // end of the first data row
  csv.insert(second, ",7");                            // one field too many on line 2
  std::ofstream(bad / "texels.csv") << csv;
  // cider's own fit.json records texels.csv: the edit is found as damage.
  try {
    fit::read_surface_fit(bad.string());
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("texels.csv: " + std::to_string(csv.size()) + " bytes where " +
                                         std::to_string(csv.size() - 2) + " were written"),
              std::string::npos)
        << e.what();
  }
  // A fit written by another tool records no files: the row parser names the line.
  json m = json::parse(slurp(bad / "fit.json"));
  m.erase("files");
  std::ofstream(bad / "fit.json") << m.dump();
  try {
    fit::read_surface_fit(bad.string());
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("texels.csv:2"), std::string::npos) << e.what();
  }
}

TEST(Eval, SeveralFitsInOnePassEqualOneAtATime) {
  const fs::path out = tiny().dir / "run";
  if (!fs::exists(out / "fit-cider-fast" / "fit.json")) run_pipeline(tiny_options(out.string()));  // own process under ctest
  // A second fit of the same samples with other fitted texels (a higher sample threshold),
  // so the one-pass evaluation needs two ceiling groups.
  fit::FitSettings lm = fit::preset("paper-ceramic", fit::Method::LM);
  lm.min_samples = 40;
  const std::string lm_dir = (tiny().dir / "fit-lm").string();
  fit::fit_samples_file((out / "samples.bin").string(), lm, {.out_dir = lm_dir, .force = true, .progress = false});
  const std::string cider_dir = (out / "fit-cider-fast").string();
  EvalOptions o;
  o.samples = (out / "samples.bin").string();
  o.progress = false;
  const std::vector<json> together =
      evaluate_fits((out / "capture").string(), {cider_dir, lm_dir},
                    {(tiny().dir / "together-cider").string(), (tiny().dir / "together-lm").string()}, o);
  ASSERT_EQ(together.size(), 2u);
  const std::string dirs[2] = {cider_dir, lm_dir};
  for (int i = 0; i < 2; ++i) {
    o.out_dir = (tiny().dir / ("alone-" + std::to_string(i))).string();
    const json alone = evaluate_fit((out / "capture").string(), dirs[i], o);
    for (const char* k : {"psnr", "per_view", "pixels", "truth", "summary", "comparisons"}) {
      EXPECT_EQ(alone[k], together[size_t(i)][k]) << dirs[i] << ": " << k;
    }
  }
  // The two fits fit different texels, so their scored pixels differ.
  EXPECT_NE(together[0]["pixels"]["scored"], together[1]["pixels"]["scored"]);
}

// A view's captures are read and scored in parallel: the scores must be the same sums at any
// thread count.
TEST(Eval, ScoresDoNotDependOnTheThreadCount) {
  const fs::path out = tiny().dir / "run";
  if (!fs::exists(out / "fit-cider-fast" / "fit.json")) run_pipeline(tiny_options(out.string()));  // own process under ctest
  EvalOptions o;
  o.samples = (out / "samples.bin").string();
  o.progress = false;
  json at[2];
  for (const int threads : {1, 2}) {
    tbb::global_control limit(tbb::global_control::max_allowed_parallelism, size_t(threads));
    o.out_dir = (tiny().dir / ("threads-" + std::to_string(threads))).string();
    at[threads - 1] = evaluate_fit((out / "capture").string(), (out / "fit-cider-fast").string(), o);
  }
  ASSERT_GT(at[0]["pixels"]["scored"].get<uint64_t>(), 0u);
  for (const char* k : {"psnr", "per_view", "pixels", "truth", "summary", "comparisons"}) {
    ASSERT_TRUE(at[0].contains(k) && at[1].contains(k)) << k;  // a missing field would compare null to null
    EXPECT_EQ(at[0][k], at[1][k]) << k;
  }
}

// The tiny ball with fine normal detail in a glTF normal map: the resampler sees the mesh
// normals only, and co-estimating the normal recovers the detail (the fitted normals end
// much closer to the true shading normals than the mesh's) and fits the captures better.
TEST(Pipeline, NormalCoEstimationRecoversNormalMapDetail) {
  const fs::path dir = test::temp_dir("eval_normal_map");
  Mesh ball = test::uv_sphere_mesh({0, 0.05, 0}, 0.03, 48, 96);
  const std::string scene = (dir / "ball.gltf").string();
  test::write_gltf(scene, {ball}, {tiny_material()});
  // A smooth tilt field, about 10 degrees: n_ts = normalize(gx, gy, 1) in 8-bit RGB.
  const int W = 64, H = 64;
  std::vector<unsigned char> px(size_t(W) * H * 3);
  for (int j = 0; j < H; ++j)
    for (int i = 0; i < W; ++i) {
      const double u = (i + 0.5) / W, v = (j + 0.5) / H;
      const Vec3 n = glm::normalize(Vec3(0.18 * std::sin(2 * test::kPi * u), 0.12 * std::cos(2 * test::kPi * 2 * v), 1.0));
      for (int c = 0; c < 3; ++c) px[3 * (size_t(j) * W + i) + c] = (unsigned char)std::lround((n[c] * 0.5 + 0.5) * 255);
    }
  {
    auto out = OIIO::ImageOutput::create((dir / "bumps.png").string());
    ASSERT_TRUE(out && out->open((dir / "bumps.png").string(), OIIO::ImageSpec(W, H, 3, OIIO::TypeDesc::UINT8)));
    ASSERT_TRUE(out->write_image(OIIO::TypeDesc::UINT8, px.data()) && out->close());
  }
  json g = json::parse(std::ifstream(scene));
  g["images"] = {{{"uri", "bumps.png"}}};
  g["textures"] = {{{"source", 0}}};
  g["materials"][0]["normalTexture"] = {{"index", 0}};
  std::ofstream(scene) << g.dump(1);

  PipelineOptions o = tiny_options((dir / "run").string());
  o.scene = scene;
  o.methods = {MethodSpec::parse("cider:fast"), MethodSpec::parse("cider:fast+normals")};
  run_pipeline(o);
  const json plain = json::parse(std::ifstream(dir / "run" / "eval-cider-fast" / "eval.json"))["summary"];
  const json fitted = json::parse(std::ifstream(dir / "run" / "eval-cider-fast+normals" / "eval.json"))["summary"];
  // Without co-estimation the normal error is the detail itself (the mesh normal's angle to
  // the shading normal); with it, the detail is mostly recovered.
  const double mesh_err = plain["normal_error_deg"].get<double>(), fit_err = fitted["normal_error_deg"].get<double>();
  std::fprintf(stderr, "normal map ball: median normal error %.2f deg (mesh) -> %.2f deg (fitted); PSNR train %.2f -> %.2f dB\n",
               mesh_err, fit_err, plain["psnr_train_db"].get<double>(), fitted["psnr_train_db"].get<double>());
  EXPECT_GT(mesh_err, 3.0);
  EXPECT_LT(fit_err, 0.3 * mesh_err);
  EXPECT_GT(fitted["psnr_train_db"].get<double>(), plain["psnr_train_db"].get<double>() + 3.0);
}

namespace {
// A sweep of LM on the tiny ball at 8 texels per UV unit over `grid`, and how many renders
// and samples files it made.
struct TinySweep {
  fs::path dir;
  std::string cfg_path;
  SweepOptions so;
  json result;
  int renders = 0, samples = 0;
};
TinySweep tiny_sweep(const std::string& name, const json& grid, const json& base_extra = json::object()) {
  TinySweep t;
  t.dir = test::temp_dir(name);
  json base = {{"atlas", 8}, {"cameras", "true"}, {"preset", "fast"}};
  base.update(base_extra);
  json cfg = {{"name", name}, {"scene", tiny().scene}, {"rig", tiny().rig}, {"base", base}, {"grid", grid}};
  if (grid.contains("scene")) cfg.erase("scene");
  t.cfg_path = (t.dir / "sweep.json").string();
  std::ofstream(t.cfg_path) << cfg.dump(2);
  t.so.out_dir = (t.dir / "out").string();
  t.so.plots = false;
  t.so.progress = false;
  t.result = run_sweep(t.cfg_path, t.so);
  for (const auto& e : fs::directory_iterator(t.dir / "out" / "renders")) t.renders += e.is_directory();
  for (const auto& e : fs::directory_iterator(t.dir / "out" / "samples")) t.samples += e.is_directory();
  return t;
}
}  // namespace

// A small sweep on the tiny ball: 2 noise levels x 2 normal-noise levels x LM. Shared stages
// are shared (one render per noise level, one samples file per resampling), a re-run does no
// work, the table holds every point, and the study axes move the scores the right way.
TEST(Sweep, RunsTheGridSharesStagesAndResumes) {
  const TinySweep t = tiny_sweep("sweep", {{"noise_gain", {0, 300}}, {"normal_noise_deg", {0, 4}}, {"methods", {"lm"}}});
  const fs::path& dir = t.dir;
  const std::string& cfg_path = t.cfg_path;
  const SweepOptions& so = t.so;
  const json& r = t.result;
  ASSERT_EQ(r["rows"].size(), 4u);
  EXPECT_EQ(t.renders, 2);  // one per noise level, shared by both normal-noise levels
  EXPECT_EQ(t.samples, 4);
  // The table: a header and one line per row.
  std::ifstream csv(dir / "out" / "sweep.csv");
  int lines = 0;
  for (std::string l; std::getline(csv, l);) ++lines;
  EXPECT_EQ(lines, 5);
  auto at = [&](double gain, double nn) {
    for (const json& row : r["rows"])
      if (row["noise_gain"].get<double>() == gain && row["normal_noise_deg"].get<double>() == nn) return row;
    return json();
  };
  // Noise lowers the PSNR; normal noise shows as normal error of about the median of
  // |N(0, 4 deg)| (2.7 deg) and lowers the PSNR too.
  EXPECT_LT(at(300, 0)["psnr_train_db"].get<double>(), at(0, 0)["psnr_train_db"].get<double>());
  EXPECT_LT(at(0, 4)["psnr_train_db"].get<double>(), at(0, 0)["psnr_train_db"].get<double>());
  EXPECT_TRUE(at(0, 0)["normal_error_deg"].is_null());
  EXPECT_NEAR(at(0, 4)["normal_error_deg"].get<double>(), 0.674 * 4, 0.6);
  // A finished sweep re-runs nothing: the state file is unchanged.
  const std::string state = slurp(dir / "out" / "sweep-state.json");
  const json again = run_sweep(cfg_path, so);
  EXPECT_EQ(slurp(dir / "out" / "sweep-state.json"), state);
  EXPECT_EQ(again["rows"], r["rows"]);
  // A malformed grid names the file and the axis.
  std::ofstream(cfg_path) << json{{"scene", tiny().scene}, {"grid", {{"atlas", json::array()}}}}.dump();
  try {
    run_sweep(cfg_path, so);
    FAIL() << "empty axis accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("grid.atlas"), std::string::npos) << e.what();
  }
}

// The model-mismatch study: a scene axis over the tiny ball glazed in each family, both
// families fitted to both captures by LM. A family fitted to a capture of its own recovers
// the BRDF where the samples saw it; fitted to the other family it cannot. (PSNR is compared
// on the microfacet capture only: LM's Lafortune lobes, without the peak bound, extrapolate
// to directions no sample saw and re-render below the normalised microfacet fit even on
// their own capture.)
TEST(Sweep, SceneAxisFitsEachFamilyToBoth) {
  const fs::path mf_scene = tiny().dir / "ball_microfacet.gltf";
  {
    json g = json::parse(std::ifstream(tiny().scene));
    g["extensionsUsed"] = {"CIDER_microfacet"};
    g["materials"][0] = {{"name", "glaze"},
                         {"pbrMetallicRoughness", {{"baseColorFactor", {0.55, 0.35, 0.2, 1.0}}, {"metallicFactor", 0.1},
                                                   {"roughnessFactor", 0.5}}},
                         {"extensions", {{"CIDER_microfacet", json::object()}}}};
    std::ofstream(mf_scene) << g.dump(1);
  }
  const TinySweep t = tiny_sweep("sweep_family", {{"scene", {tiny().scene, mf_scene.string()}},
                                                  {"methods", {"lm:fast", "lm:fast@microfacet"}}});
  ASSERT_EQ(t.result["rows"].size(), 4u);
  EXPECT_EQ(t.renders, 2);  // one per scene
  auto at = [&](const std::string& scene, const std::string& method) {
    for (const json& row : t.result["rows"])
      if (row["scene"] == scene && row["method"] == method) return row;
    ADD_FAILURE() << "no row " << scene << " " << method;
    return json();
  };
  for (const auto& [scene, own, other] : {std::tuple{"ball", "lm:fast", "lm:fast@microfacet"},
                                          std::tuple{"ball_microfacet", "lm:fast@microfacet", "lm:fast"}}) {
    const json o = at(scene, own), x = at(scene, other);
    EXPECT_LT(o["brdf_relative_rmse_observed"].get<double>(), 0.05) << scene;
    EXPECT_GT(x["brdf_relative_rmse_observed"].get<double>(), 1.5 * o["brdf_relative_rmse_observed"].get<double>()) << scene;
    if (std::string(scene) == "ball_microfacet") {
      EXPECT_GT(o["psnr_train_db"].get<double>(), x["psnr_train_db"].get<double>() + 10) << scene;
      EXPECT_GT(o["psnr_train_db"].get<double>(), 40.0) << scene;
    }
    std::printf("%s: own %s %.2f dB (ceiling %.2f, BRDF obs %.4f), other %s %.2f dB (BRDF obs %.4f)\n", scene, own,
                o["psnr_train_db"].get<double>(), o["psnr_train_truth_at_texels_db"].get<double>(),
                o["brdf_relative_rmse_observed"].get<double>(), other, x["psnr_train_db"].get<double>(),
                x["brdf_relative_rmse_observed"].get<double>());
  }
}

// The rig axis: one render per variant, each with its patch (more lamps: more captures and
// more samples per texel), the rows name the variant and the capture cost; a variant the rig
// file may not hold is refused, naming it, before any point runs.
TEST(Sweep, RigAxisRendersEachVariant) {
  const Rig rig = Rig::load(tiny().rig);
  const json more_lamps = {{"lamps", {{"elevations_deg", {5, 15, 25, 35, 45, 55, 65, 75, 85}},
                                      {"intensity_W_per_sr", std::vector<double>(9, rig.lamp_intensities[0])}}}};
  const TinySweep t = tiny_sweep("sweep_rig", {{"rig", {{{"name", "base"}, {"patch", json::object()}},
                                                        {{"name", "more_lamps"}, {"patch", more_lamps}}}},
                                               {"methods", {"lm"}}});
  ASSERT_EQ(t.result["rows"].size(), 2u);
  EXPECT_EQ(t.renders, 2);
  const json& a = t.result["rows"][0];
  const json& b = t.result["rows"][1];
  EXPECT_EQ(a["rig"], "base");
  EXPECT_EQ(b["rig"], "more_lamps");
  EXPECT_EQ(a["captures"].get<size_t>(), size_t(rig.capture_count()));
  EXPECT_EQ(b["captures"].get<size_t>(), size_t(rig.view_count()) * rig.arm_angles.size() * 9);
  EXPECT_GT(a["render_s"].get<double>(), 0.0);
  EXPECT_GT(b["render_s"].get<double>(), 0.0);
  EXPECT_NE(a["point"], b["point"]);
  EXPECT_TRUE(fs::exists(t.dir / "out" / "renders" / "rig_more_lamps_noise_0" / "capture" / "manifest.json"));
  // The variant's rig is in its capture's manifest: 9 lamps on the arm.
  const json m = json::parse(std::ifstream(t.dir / "out" / "renders" / "rig_more_lamps_noise_0" / "capture" / "manifest.json"));
  EXPECT_EQ(m["rig"]["lamps"]["elevations_deg"].size(), 9u);
  // A bad variant: refused by name before rendering.
  json cfg = json::parse(std::ifstream(t.cfg_path));
  cfg["grid"]["rig"][1]["patch"] = {{"lamps", {{"elevations_deg", "many"}}}};
  std::ofstream(t.cfg_path) << cfg.dump(2);
  try {
    run_sweep(t.cfg_path, t.so);
    ADD_FAILURE() << "a bad rig variant was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("more_lamps"), std::string::npos) << e.what();
  }
  cfg["grid"]["rig"][1] = {{"name", "base"}, {"patch", json::object()}};
  std::ofstream(t.cfg_path) << cfg.dump(2);
  EXPECT_THROW(run_sweep(t.cfg_path, t.so), Error);  // two variants of one name
}

// The calibration-error axis: one render, one samples file per camera error, and a pose
// error lowers the PSNR (the samples are misregistered; the evaluation renders with the
// true cameras).
TEST(Sweep, CameraErrorAxisSharesTheRenderAndCostsPsnr) {
  // Nearest-texel re-renders: LM (no peak bound) leaves a few texels of this sparse rig with
  // lobes that grow without bound towards grazing (BRDF error p90 ~ 1e4), and a bilinear
  // lookup spreads each over its neighbours' cells, so those texels, not the pose error,
  // would decide the PSNR (measured: 22.0 dB bilinear, 27.9 dB nearest without camera error).
  const TinySweep t = tiny_sweep("sweep_camera",
                                 {{"camera_error_deg", {0, 0.5}}, {"camera_error_mm", {0, 2}}, {"methods", {"lm"}}},
                                 {{"texel_filter", "nearest"}});
  const json& r = t.result;
  ASSERT_EQ(r["rows"].size(), 4u);
  EXPECT_EQ(t.renders, 1);
  EXPECT_EQ(t.samples, 4);
  auto psnr = [&](double deg, double mm) {
    for (const json& row : r["rows"])
      if (row["camera_error_deg"].get<double>() == deg && row["camera_error_mm"].get<double>() == mm)
        return row["psnr_train_db"].get<double>();
    return std::nan("");
  };
  EXPECT_LT(psnr(0.5, 0), psnr(0, 0));
  EXPECT_LT(psnr(0, 2), psnr(0, 0));
  EXPECT_LT(psnr(0.5, 2), psnr(0, 0));
}

// base.budget: every row carries the five rungs; a point with a camera error gets its own
// true-camera samples beside its samples file, and its calibration rung costs PSNR.
TEST(Sweep, BudgetRungsInEveryRow) {
  const TinySweep t = tiny_sweep("sweep_budget", {{"camera_error_deg", {0, 0.5}}, {"methods", {"lm"}}},
                                 {{"budget", true}, {"texel_filter", "nearest"}});
  ASSERT_EQ(t.result["rows"].size(), 2u);
  for (const json& row : t.result["rows"])
    for (const char* rung : {"truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras", "as_measured"})
      EXPECT_TRUE(row[std::string("budget_") + rung + "_train_db"].is_number()) << rung << " " << row.dump();
  const json& bad = t.result["rows"][1];
  ASSERT_EQ(bad["camera_error_deg"].get<double>(), 0.5);
  EXPECT_LT(bad["budget_as_measured_train_db"].get<double>(), bad["budget_true_cameras_train_db"].get<double>());
  int true_camera_files = 0;
  for (const auto& e : fs::recursive_directory_iterator(t.dir / "out" / "samples"))
    true_camera_files += e.path().filename() == "samples-true-cameras.bin";
  EXPECT_EQ(true_camera_files, 1);  // only the point with a camera error needs one
}

// The samples-per-texel axis: at most N samples per texel, a subset that nests as N grows.
TEST(Pipeline, MaxSamplesPerTexelKeepsANestedSubset) {
  const fs::path dir = test::temp_dir("max_samples");
  PipelineOptions o = tiny_options((dir / "all").string());
  o.methods = {MethodSpec::parse("lm")};
  run_pipeline(o);
  const fit::SamplesFile all = fit::read_samples((dir / "all" / "samples.bin").string());
  ResampleOptions ro;
  ro.texels.atlas_resolution = o.atlas;
  ro.progress = false;
  ro.max_samples = 10;
  resample_capture((dir / "all" / "capture").string(), (dir / "ten.bin").string(), ro);
  ro.max_samples = 20;
  resample_capture((dir / "all" / "capture").string(), (dir / "twenty.bin").string(), ro);
  const fit::SamplesFile ten = fit::read_samples((dir / "ten.bin").string()),
                         twenty = fit::read_samples((dir / "twenty.bin").string());
  ASSERT_EQ(ten.texels.size(), all.texels.size());
  size_t capped = 0;
  for (size_t t = 0; t < all.texels.size(); ++t) {
    EXPECT_EQ(ten.texels[t].count, std::min<uint32_t>(10, all.texels[t].count));
    capped += all.texels[t].count > 10;
    std::set<uint32_t> in20;
    for (uint32_t k = 0; k < twenty.texels[t].count; ++k) in20.insert(twenty.samples[twenty.texels[t].first + k].capture);
    for (uint32_t k = 0; k < ten.texels[t].count; ++k)
      EXPECT_TRUE(in20.count(ten.samples[ten.texels[t].first + k].capture)) << "texel " << t;
  }
  EXPECT_GT(capped, 10u);
}
