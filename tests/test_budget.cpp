// The error budget (docs/evaluation.md): its oracles against constructed cases (coverage of a
// lobe the samples miss, exact samples of a flat Lambertian patch) and its rungs against
// identities that must hold bit for bit (a fit holding the true parameters renders exactly as
// the truth_at_texels rung; a method fitted to exact samples scores the same on both of the
// rungs that feed it those samples).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <nlohmann/json.hpp>

#include "cider/capture.h"
#include "cider/eval/budget.h"
#include "cider/eval/evaluate.h"
#include "cider/eval/pipeline.h"
#include "cider/eval/texel_map.h"
#include "cider/error.h"
#include "cider/files.h"
#include "cider/fit/surface.h"
#include "cider/resample.h"
#include "cider/rig.h"
#include "test_util.h"

using namespace cider;
using namespace cider::eval;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {

// Every folder this file's tests make (removed by test_util.h's TempDirs when they pass).
const fs::path& root() {
  static const fs::path p = test::temp_dir("budget");
  return p;
}

std::string small_rig(const fs::path& dir) {
  const json j = test::small_rig_json();
  const std::string path = (dir / "rig.json").string();
  std::ofstream(path) << j.dump(2);
  return path;
}

// Lambert + one broad lobe, constant (in the model family of a 1-lobe fit).
json ball_material() {
  double c = std::pow(0.3 * 7 / (2 * test::kPi), 1.0 / 5);
  return {{"rho_d", {0.55, 0.35, 0.2}}, {"lobes", {{{"C", {-c, -c, c}}, {"n", 5.0}}}}};
}

struct Ball {
  fs::path dir;
  std::string scene, rig, capture, samples, perfect;
};

// The ball rendered and resampled with the true cameras, and its perfect samples.
const Ball& ball() {
  static Ball b = [] {
    Ball x;
    x.dir = root() / "ball";
    fs::create_directories(x.dir);
    x.scene = (x.dir / "ball.gltf").string();
    test::write_gltf(x.scene, {test::uv_sphere_mesh({0, 0.05, 0}, 0.03, 48, 96)}, {ball_material()});
    x.rig = small_rig(x.dir);
    CaptureOptions co;
    co.out_dir = x.capture = (x.dir / "capture").string();
    co.progress = false;
    render_capture(x.scene, Rig::load(x.rig), co);
    ResampleOptions ro;
    ro.texels.atlas_resolution = 8;
    ro.progress = false;
    x.samples = (x.dir / "samples.bin").string();
    resample_capture(x.capture, x.samples, ro);
    x.perfect = (x.dir / "samples-perfect.bin").string();
    write_perfect_samples(x.capture, x.samples, x.perfect);
    return x;
  }();
  return b;
}

fit::FitSettings lm_settings() {
  fit::FitSettings s = fit::preset("fast", fit::Method::LM);
  s.model.lobes = 1;
  s.min_samples = 20;
  return s;
}

// A fit folder written by hand: every texel with enough samples holds the true parameters
// (rho_d scaled by `rho_scale`: 1 for the truth itself).
void write_truth_fit(const std::string& dir, const std::string& samples_path, double rho_scale = 1.0) {
  const fit::SamplesFile sf = fit::read_samples(samples_path);
  const json manifest = load_manifest(ball().capture);
  auto scene = Scene::load_gltf((fs::path(ball().capture) / manifest["scene"]["file"].get<std::string>()).string());
  const fit::FitSettings s = lm_settings();
  fs::create_directories(dir);
  std::string csv = fit::csv_header(s.model) + "\n";
  for (size_t i = 0; i < sf.texels.size(); ++i) {
    const fit::TexelRecord& r = sf.texels[i];
    fit::TexelFit t;
    t.id = r.id;
    t.samples = r.count;
    t.status = int(r.count) >= s.min_samples ? fit::TexelStatus::Ok : fit::TexelStatus::TooFewSamples;
    t.params = fit::Params{scene->materials()[0].at(Vec2(r.uv[0], r.uv[1])).lafortune};
    t.params.rho_d *= rho_scale;
    t.lobes = s.model.lobes;
    t.run.message = "written by the test";
    csv += fit::csv_row(t, s.model) + "\n";
  }
  write_file_atomic((fs::path(dir) / "texels.csv").string(), csv);
  const json info = {{"format", "cider-fit"}, {"format_version", fit::kFitFormatVersion}, {"samples", samples_path},
                     {"config_hash", fit::fit_config_hash(s.to_json(), sf.content_hash)}, {"settings", s.to_json()},
                     {"status", "complete"}, {"texels", sf.texels.size()}};
  write_file_atomic((fs::path(dir) / "fit.json").string(), info.dump(2));
}

void expect_same_psnr(const json& a, const json& b, const char* what) {
  EXPECT_EQ(a["psnr_train_db"], b["psnr_train_db"]) << what;
  EXPECT_EQ(a["psnr_heldout_db"], b["psnr_heldout_db"]) << what;
}

// A blended BRDF against the weighted sum of the texels' own BRDFs (weights w, normalised) at
// random direction pairs.
void expect_weighted_sum(const Reflectance& b, const std::vector<TexelShading>& shading, const std::vector<double>& w,
                         uint64_t seed, int trials) {
  double total = 0;
  for (double v : w) total += v;
  std::mt19937_64 g(seed);
  for (int trial = 0; trial < trials; ++trial) {
    const Vec3 wi = test::random_hemisphere(g), wo = test::random_hemisphere(g);
    Vec3 expect(0.0);
    for (size_t k = 0; k < w.size(); ++k) expect += (w[k] / total) * shading[k].brdf.eval(wi, wo);
    const Vec3 got = b.eval(wi, wo);
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(got[c], expect[c], 1e-12 * (1 + expect[c])) << "trial " << trial;
  }
}

}  // namespace

TEST(Budget, CoverageSplitsObservedWeakAndUnobservedLobes) {
  // Three texels facing +z; the truth has a broad and a sharp mirror lobe (n = 300).
  fit::SamplesFile f;
  TexelTruth t;
  Lafortune brdf;
  brdf.rho_d = {0.3, 0.3, 0.3};
  brdf.lobe_count = 2;
  brdf.lobes[0] = {-0.9, -0.9, 0.9, 10};
  brdf.lobes[1] = {-1.0, -1.0, 1.0, 300};
  auto unit = [](Vec3 v) { return glm::normalize(v); };
  auto add = [&](const std::vector<std::pair<Vec3, Vec3>>& dirs) {
    fit::TexelRecord r;
    r.id = f.texels.size();
    r.surface_id = 0;
    std::vector<fit::SampleRecord> s;
    for (const auto& [wi, wo] : dirs)
      s.push_back({{float(wi.x), float(wi.y), float(wi.z)}, {float(wo.x), float(wo.y), float(wo.z)}, {0.1f, 0.1f, 0.1f}, 0});
    f.add(r, s);
    t.brdf.push_back(Reflectance::of(brdf));
    t.normal.push_back({0, 0, 1});
  };
  const Vec3 wi = unit({0.5, 0, 1});
  // 0: a camera at the mirror direction of the lamp: both lobes at their peak.
  add({{wi, unit({-0.5, 0, 1})}, {wi, unit({0, 0.3, 1})}});
  // 1: 40 degrees off the mirror direction only: the sharp lobe is never seen (its value
  //    there is ~e^-70 of its peak), the broad one is.
  add({{wi, unit({0.3, 0.6, 1})}, {unit({0, 0.5, 1}), unit({0.4, 0, 1})}});
  // 2: 5 degrees off the mirror direction: the sharp lobe at cos(5 deg)^300 = 0.32 of its peak.
  const double a = 5.0 * test::kPi / 180, m = std::atan2(0.5, 1.0);
  add({{wi, Vec3(-std::sin(m + a), 0, std::cos(m + a))}});
  const std::vector<TexelCoverage> c = coverage(f, t);
  ASSERT_EQ(c.size(), 3u);
  EXPECT_EQ(c[0].cls, CoverageClass::Observed);
  // Lobes in ascending n: [1] is the sharp one. Directions are stored as float32 (relative
  // rounding ~6e-8), which n = 300 amplifies to ~2e-5 in the lobe's value.
  EXPECT_NEAR(c[0].lobe[1], 1.0, 3e-5);
  EXPECT_EQ(c[1].cls, CoverageClass::Unobserved);
  EXPECT_LT(c[1].lobe[1], 1e-10);
  EXPECT_GT(c[1].lobe[0], 0.05);  // the broad lobe was seen
  EXPECT_EQ(c[2].cls, CoverageClass::Weak);
  EXPECT_NEAR(c[2].lobe[1], std::pow(std::cos(a), 300), 3e-5);
  EXPECT_NEAR(Lafortune::lobe_peak(brdf.lobes[1]), 1.0, 1e-15);
  EXPECT_NEAR(Lafortune::lobe_peak({-0.5, -0.5, 1.2, 4}), std::pow(1.2, 4), 1e-12);
}

TEST(Budget, SamplesOfAFlatLambertianPatchMatchTheirExactValues) {
  const fs::path dir = root() / "plane";
  fs::create_directories(dir);
  const std::string scene = (dir / "plane.gltf").string();
  Mesh plane = test::plane_mesh(0.1, 0.0);
  plane.uvs = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
  test::write_gltf(scene, {plane}, {json{{"rho_d", {0.6, 0.4, 0.3}}}});
  CaptureOptions co;
  co.out_dir = (dir / "capture").string();
  co.progress = false;
  render_capture(scene, Rig::load(small_rig(dir)), co);
  ResampleOptions ro;
  ro.texels.atlas_resolution = 16;
  ro.progress = false;
  const std::string samples = (dir / "samples.bin").string();
  resample_capture(co.out_dir, samples, ro);
  const fit::SamplesFile f = fit::read_samples(samples);
  auto sc = Scene::load_gltf(scene);
  const SampleErrors e = sample_errors(f, texel_truth(f, *sc));
  const json& rel = e.summary["relative_error"];
  ASSERT_GT(rel["count"].get<size_t>(), 1000u);
  // A Lambertian plane's radiance is smooth across a pixel: bilinear reading and pixel
  // integration cost far less than 1e-3 (noise-free capture, point lamps).
  EXPECT_LT(rel["p99"].get<double>(), 1e-3) << e.summary.dump(2);
  EXPECT_LT(rel["max"].get<double>(), 1e-3) << e.summary.dump(2);
  EXPECT_EQ(e.summary["highlight"]["samples"].get<size_t>(), 0u);  // no lobes: no highlight
}

TEST(Budget, PerfectSamplesAreExactAndIdempotent) {
  const fit::SamplesFile f = fit::read_samples(ball().samples), p = fit::read_samples(ball().perfect);
  ASSERT_EQ(f.samples.size(), p.samples.size());
  auto sc = Scene::load_gltf(ball().scene);
  const TexelTruth t = texel_truth(p, *sc);
  // The exact value of a texel facing its true normal is the BRDF itself (no irradiance ratio).
  const Lafortune truth = sc->materials()[0].at(Vec2(p.texels[10].uv[0], p.texels[10].uv[1])).lafortune;
  for (uint64_t j = p.texels[10].first; j < p.texels[10].first + p.texels[10].count; ++j) {
    const fit::SampleRecord& s = p.samples[j];
    const Vec3 v = truth.eval({s.wi[0], s.wi[1], s.wi[2]}, {s.wo[0], s.wo[1], s.wo[2]});
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(s.rgb[c], v[c], 1e-6 * v[c] + 1e-9);
  }
  // Their error against the exact values is the float32 rounding of the stored reflectance
  // (relative 6e-8 at most); the measured samples' is small but far above it.
  EXPECT_LT(sample_errors(p, t).summary["relative_rmse"].get<double>(), 1e-7);
  const double measured = sample_errors(f, texel_truth(f, *sc)).summary["relative_rmse"].get<double>();
  EXPECT_GT(measured, 1e-5);
  EXPECT_LT(measured, 0.05);
  // Perfect samples of perfect samples are the same samples.
  const std::string again = (ball().dir / "samples-perfect-2.bin").string();
  write_perfect_samples(ball().capture, ball().perfect, again);
  const fit::SamplesFile q = fit::read_samples(again);
  ASSERT_EQ(q.samples.size(), p.samples.size());
  for (size_t j = 0; j < p.samples.size(); ++j)
    for (int c = 0; c < 3; ++c) ASSERT_EQ(q.samples[j].rgb[c], p.samples[j].rgb[c]) << j;
}

TEST(Budget, PerfectSamplesRungEqualsAsMeasuredOnExactSamples) {
  // The method's own samples are already exact: fitting their perfect version is the same fit
  // on the same numbers, so the two rungs must agree exactly.
  const fs::path dir = ball().dir / "exact";
  const std::string again = (dir / "samples-perfect-of-perfect.bin").string();
  fs::create_directories(dir);
  write_perfect_samples(ball().capture, ball().perfect, again);
  const fit::FitSettings s = lm_settings();
  fit::SurfaceFitOptions fo{.out_dir = (dir / "fit").string(), .resume = false, .force = true, .progress = false};
  fit::fit_samples_file(ball().perfect, s, fo);
  fit::SurfaceFitOptions fp{.out_dir = (dir / "fit-perfect").string(), .resume = false, .force = true, .progress = false};
  fit::fit_samples_file(again, s, fp);
  EvalOptions eo;
  eo.samples = ball().perfect;
  eo.progress = false;
  const json ev = evaluate_fits(ball().capture,
                                {FitToEvaluate{fo.out_dir, (dir / "eval").string(),
                                               BudgetFits{"", "", fp.out_dir, again}}},
                                eo)
                      .at(0);
  const json& r = ev["budget"]["rungs"];
  expect_same_psnr(r["perfect_samples"], r["as_measured"], "perfect_samples vs as_measured");
  EXPECT_EQ(r["perfect_samples"]["brdf_relative_rmse"], r["as_measured"]["brdf_relative_rmse"]);
  // ...and each rung is the fit it names (equal numbers, different fits and samples).
  EXPECT_EQ(r["perfect_samples"]["fit"], fp.out_dir);
  EXPECT_EQ(r["perfect_samples"]["samples"], again);
  EXPECT_EQ(r["as_measured"]["fit"], fo.out_dir);
  EXPECT_TRUE(r["as_measured"]["psnr_train_db"].is_number());
  // LM on exact in-family samples recovers the truth: close to the truth_at_texels rung.
  EXPECT_GT(r["as_measured"]["psnr_train_db"].get<double>(), 45.0) << r.dump(2);
}

TEST(Budget, TruthAtTexelsEqualsAFitHoldingTheTrueParametersBitForBit) {
  const fs::path dir = ball().dir / "truth-fit";
  write_truth_fit((dir / "fit").string(), ball().samples);
  write_truth_fit((dir / "fit-perfect").string(), ball().perfect);
  EvalOptions eo;
  eo.samples = ball().samples;
  eo.progress = false;
  const json ev = evaluate_fits(ball().capture,
                                {FitToEvaluate{(dir / "fit").string(), (dir / "eval").string(),
                                               BudgetFits{"", "", (dir / "fit-perfect").string(), ball().perfect}}},
                                eo)
                      .at(0);
  const json& r = ev["budget"]["rungs"];
  expect_same_psnr(r["truth_at_texels"], r["as_measured"], "truth_at_texels vs a fit of the truth");
  expect_same_psnr(r["perfect_samples"], r["as_measured"], "the same parameters from the perfect samples");
  EXPECT_EQ(r["truth_at_texels"]["relative_rmse_linear_train"], r["as_measured"]["relative_rmse_linear_train"]);
  EXPECT_EQ(r["as_measured"]["brdf_relative_rmse"].get<double>(), 0.0);
  // The scene has no normal map and a constant material: truth at the points is truth at
  // the texels here, up to the frame (the mesh's interpolated frame either way).
  EXPECT_TRUE(ev["budget"]["ordered"].get<bool>()) << ev["budget"].dump(2);
  EXPECT_EQ(ev["budget"]["costs_db"].size(), 4u);
  // The rungs come from their own maps: a fit that is not the truth (rho_d 10 % low) scores
  // below the same truth_at_texels rung, and so does its perfect-samples twin.
  write_truth_fit((dir / "fit-off").string(), ball().samples, 0.9);
  write_truth_fit((dir / "fit-off-perfect").string(), ball().perfect, 0.9);
  const json off = evaluate_fits(ball().capture,
                                 {FitToEvaluate{(dir / "fit-off").string(), (dir / "eval-off").string(),
                                                BudgetFits{"", "", (dir / "fit-off-perfect").string(), ball().perfect}}},
                                 eo)
                       .at(0)["budget"]["rungs"];
  expect_same_psnr(off["truth_at_texels"], r["truth_at_texels"], "truth_at_texels does not depend on the fit");
  EXPECT_LT(off["as_measured"]["psnr_train_db"].get<double>(), 40.0) << off.dump(2);
  EXPECT_EQ(off["perfect_samples"]["fit"], (dir / "fit-off-perfect").string());
  EXPECT_GT(off["as_measured"]["brdf_relative_rmse"].get<double>(), 0.01);
}

TEST(Budget, PipelineWritesEveryRungForEveryMethod) {
  PipelineOptions o;
  o.scene = ball().scene;
  o.rig = ball().rig;
  o.out_dir = (root() / "run").string();
  o.methods = {MethodSpec::parse("lm"), MethodSpec::parse("lm+normals")};
  o.cameras = "true";
  o.atlas = 8;
  o.budget = true;
  o.progress = false;
  o.plots = false;
  PipelineResult res = run_pipeline(o);
  const json& methods = res.report.at("methods");
  ASSERT_EQ(methods.size(), 2u);
  for (const json& m : methods) {
    ASSERT_TRUE(m.contains("budget")) << m.dump(2);
    for (const char* rung : {"truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras", "as_measured"}) {
      ASSERT_TRUE(m["budget"].contains(rung)) << rung;
      for (const char* k : {"psnr_train_db", "psnr_heldout_db", "brdf_relative_rmse", "brdf_relative_rmse_observed"})
        EXPECT_TRUE(m["budget"][rung].contains(k)) << rung << " " << k;
    }
    // True cameras already: that rung is the as-measured fit.
    expect_same_psnr(m["budget"]["true_cameras"], m["budget"]["as_measured"], "true_cameras vs as_measured");
    EXPECT_EQ(m["budget_costs_db"].size(), 4u);
    EXPECT_TRUE(m["budget"]["as_measured"]["psnr_train_db"].is_number());
    // Every eval reports the reachable ceiling (the budget's truth_at_texels rung; the same
    // pixels here: the rungs fitted the same texels).
    EXPECT_EQ(m["psnr_train_reachable_db"], m["budget"]["truth_at_texels"]["psnr_train_db"]);
    EXPECT_EQ(m["psnr_heldout_reachable_db"], m["budget"]["truth_at_texels"]["psnr_heldout_db"]);
  }
  EXPECT_NE(read_file((root() / "run" / "report.md").string()).find("## Error budget"), std::string::npos);
  // The samples are shared: one perfect-samples file, one perfect fit per method.
  EXPECT_TRUE(fs::exists(root() / "run" / "samples-perfect.bin"));
  EXPECT_FALSE(fs::exists(root() / "run" / "samples-true-cameras.bin"));
  EXPECT_TRUE(fs::exists(root() / "run" / "budget" / "fit-lm+normals-perfect-samples" / "texels.csv"));
  // A finished folder re-runs nothing.
  for (const StageRun& s : run_pipeline(o).stages) EXPECT_FALSE(s.ran) << s.stage;
  // `cider eval --budget` (prepare_budget, then one evaluation) gives the pipeline's rungs.
  const fs::path run = root() / "run";
  const BudgetFits b = prepare_budget((run / "capture").string(), (run / "samples.bin").string(),
                                      (run / "fit-lm").string(), (root() / "eval-budget").string(), false);
  EXPECT_TRUE(b.true_cameras_fit.empty());  // the samples used the true cameras
  EvalOptions eo;
  eo.samples = (run / "samples.bin").string();
  eo.progress = false;
  const json ev =
      evaluate_fits((run / "capture").string(), {FitToEvaluate{(run / "fit-lm").string(), (root() / "eval-lm").string(), b}}, eo)
          .at(0);
  for (const char* rung : {"truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras", "as_measured"})
    expect_same_psnr(ev["budget"]["rungs"][rung], methods[0]["budget"][rung], rung);
}

TEST(TexelFilter, BilinearBlendIsTheWeightedSumOfTheTexelsBrdfValues) {
  // A 2 x 2 atlas (resolution 2): texel centres at uv 0.25 and 0.75, four different BRDFs
  // (lobe counts 1 and 2), one of them invalid.
  fit::SamplesFile f;
  f.header["texels"] = {{"atlas_resolution", 2}};
  std::vector<TexelShading> shading;
  auto lobe = [](double c, double n) { return LafortuneLobe{-c, -c, c, n}; };
  for (int j = 0; j < 2; ++j)
    for (int i = 0; i < 2; ++i) {
      fit::TexelRecord r;
      r.id = f.texels.size();
      r.surface_id = 0;
      r.uv[0] = float((i + 0.5) / 2), r.uv[1] = float((j + 0.5) / 2);
      r.position[0] = float(i * 0.01), r.position[2] = float(j * 0.01);
      r.normal[0] = 0, r.normal[1] = 1, r.normal[2] = 0;
      f.add(r, {});
      TexelShading t;
      t.valid = true;
      t.brdf.lafortune.rho_d = {0.1 + 0.2 * i, 0.3, 0.2 + 0.1 * j};
      t.brdf.lafortune.lobe_count = 1 + (i + j) % 2;
      t.brdf.lafortune.lobes[0] = lobe(0.9 + 0.05 * i, 10 + 20 * j);
      t.brdf.lafortune.lobes[1] = lobe(1.0, 200);
      shading.push_back(t);
    }
  shading[3].valid = false;  // renormalised away
  const TexelMap map(f, shading, TexelFilter::Bilinear);
  const Vec2 uv(0.4, 0.6);  // x = 0.3, y = 0.7 in texel units from texel (0, 0)
  Reflectance b;
  glm::dmat3 rot(1.0);
  bool scene_frame = true;
  const Vec3 p(0.003, 0, 0.007), up(0, 1, 0);  // on the plate, between the texel sites
  ASSERT_TRUE(map.blend(0, uv, p, up, b, rot, scene_frame));
  EXPECT_FALSE(scene_frame);
  expect_weighted_sum(b, shading, {0.7 * 0.3, 0.3 * 0.3, 0.7 * 0.7}, 5, 200);  // texels 0, 1, 2 (3 is invalid)
  // At a texel centre the blend is that texel, exactly; the nearest filter never blends.
  ASSERT_TRUE(map.blend(0, Vec2(0.25, 0.25), Vec3(0.0), up, b, rot, scene_frame));
  EXPECT_EQ(b.lafortune.rho_d, shading[0].brdf.lafortune.rho_d);
  EXPECT_EQ(parse_texel_filter("nearest", "test"), TexelFilter::Nearest);
  EXPECT_THROW(parse_texel_filter("trilinear", "test"), Error);
  const TexelMap nearest(f, shading, TexelFilter::Nearest);
  EXPECT_FALSE(nearest.blend(0, uv, p, up, b, rot, scene_frame));
  // A point far from the texels on the surface (another chart at the same uv) is not blended.
  EXPECT_FALSE(map.blend(0, uv, Vec3(0.5, 0, 0.5), up, b, rot, scene_frame));
}

TEST(Budget, SettingsAndResampleOptionsRoundTripThroughJson) {
  for (const std::string& p : fit::preset_names())
    for (fit::Method m : {fit::Method::LM, fit::Method::JDE, fit::Method::CIDER}) {
      fit::FitSettings s = fit::preset(p, m);
      s.seed = 12345678901234ull;
      s.model.normals = true;
      s.de_objective = m == fit::Method::JDE ? fit::Precision::Double : fit::Precision::Float;
      EXPECT_EQ(fit::FitSettings::from_json(s.to_json(), "test").to_json(), s.to_json()) << p;
    }
  json half = fit::preset("fast", fit::Method::CIDER).to_json();
  half["de_objective"] = "half";
  try {
    fit::FitSettings::from_json(half, "fit.json");
    FAIL() << "an unknown precision was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("de_objective"), std::string::npos) << e.what();
  }
  json broken = fit::preset("fast", fit::Method::CIDER).to_json();
  broken["jde"].erase("population");
  try {
    fit::FitSettings::from_json(broken, "fit.json");
    FAIL() << "a missing field was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("population"), std::string::npos) << e.what();
  }
  ResampleOptions r;
  r.cameras = "estimated";
  r.camera_error_deg = 0.2;
  r.max_samples = 50;
  r.seed = 99;
  EXPECT_EQ(ResampleOptions::from_json(r.to_json(), "test").to_json(), r.to_json());
}

TEST(Budget, OutsideTheModelFamilyTheBudgetSaysItIsNotAvailable) {
  // The bundled plastic (a subsurface medium): no exact samples, no true Lafortune BRDF.
  const fs::path dir = root() / "plastic";
  fs::create_directories(dir);
  for (const char* f : {"plastic.gltf", "plastic.bin"}) fs::copy_file(fs::path("scenes") / f, dir / f);
  PipelineOptions o;
  o.scene = (dir / "plastic.gltf").string();
  o.rig = ball().rig;
  o.out_dir = (dir / "run").string();
  o.methods = {MethodSpec::parse("lm")};
  o.cameras = "true";
  o.atlas = 8;
  o.budget = true;
  o.progress = false;
  o.plots = true;  // the plots of a report without truth scores (no atlas error maps) must not fail
  const PipelineResult r = run_pipeline(o);
  for (const auto& p : r.report["plots"]) EXPECT_TRUE(fs::exists(dir / "run" / p.get<std::string>())) << p;
  const json ev = json::parse(read_file((dir / "run" / "eval-lm" / "eval.json").string()));
  EXPECT_FALSE(ev["in_model_family"].get<bool>());
  ASSERT_TRUE(ev.contains("budget"));
  EXPECT_FALSE(ev["budget"].contains("rungs"));
  EXPECT_NE(ev["budget"].value("availability", "").find("subsurface plastic"), std::string::npos) << ev["budget"];
  EXPECT_FALSE(fs::exists(dir / "run" / "samples-perfect.bin"));
  EXPECT_FALSE(r.report["methods"][0].contains("budget"));
  EXPECT_NE(read_file((dir / "run" / "report.md").string()).find("Error budget of lm: not available"), std::string::npos);
}

TEST(TexelFilter, PatchTexelsBlendTheirNeighboursWithinOneSpacing) {
  // Three patch texels (no atlas grid) at the corners of an equilateral triangle of side 1 cm.
  fit::SamplesFile f;
  std::vector<TexelShading> shading;
  const double s = 0.01;
  const Vec3 site[3] = {{0, 0, 0}, {s, 0, 0}, {s / 2, 0, s * std::sqrt(3.0) / 2}};
  for (int i = 0; i < 3; ++i) {
    fit::TexelRecord r;
    r.id = f.texels.size();
    r.surface_id = 0;
    for (int c = 0; c < 3; ++c) r.position[c] = float(site[i][c]);
    r.normal[0] = 0, r.normal[1] = 1, r.normal[2] = 0;
    f.add(r, {});
    TexelShading t;
    t.valid = true;
    t.brdf.lafortune.rho_d = {0.2 + 0.3 * i, 0.4, 0.1};
    t.brdf.lafortune.lobe_count = 1;
    t.brdf.lafortune.lobes[0] = {-0.95, -0.95, 0.95, 20.0 + 40 * i};
    shading.push_back(t);
  }
  const TexelMap map(f, shading, TexelFilter::Bilinear);
  ASSERT_NEAR(map.cell_size(), s, 1e-6);
  const Vec3 up(0, 1, 0);
  Reflectance b;
  glm::dmat3 rot(1.0);
  bool scene_frame = true;
  // At a site: that texel alone (its neighbours are one spacing away, weight 0).
  ASSERT_TRUE(map.patch_blend(0, site[1], up, b, rot, scene_frame));
  EXPECT_EQ(b.lafortune.lobe_count, 1);
  EXPECT_EQ(b.lafortune.rho_d, shading[1].brdf.lafortune.rho_d);
  // Near the centroid: the three, weighted (1 - d / h)^2 (d from the stored float32 sites).
  const Vec3 c = (site[0] + site[1] + site[2]) / 3.0 + Vec3(0.001, 0, 0);
  ASSERT_TRUE(map.patch_blend(0, c, up, b, rot, scene_frame));
  EXPECT_EQ(b.lafortune.lobe_count, 3);
  double w[3], total = 0;
  for (int i = 0; i < 3; ++i) {
    const Vec3 stored(f.texels[size_t(i)].position[0], f.texels[size_t(i)].position[1], f.texels[size_t(i)].position[2]);
    const double d = glm::length(stored - c) / map.cell_size();
    total += w[i] = (1 - d) * (1 - d);
  }
  EXPECT_GT(w[0] / total, 0.2);  // every texel takes part
  expect_weighted_sum(b, shading, {w[0], w[1], w[2]}, 3, 100);
  // Out of reach of every texel: no blend (the nearest lookup takes over).
  EXPECT_FALSE(map.patch_blend(0, Vec3(0.1, 0, 0.1), up, b, rot, scene_frame));
}
