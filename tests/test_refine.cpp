// Image-space refinement (+refine, eval/refine.h): recovery of detail finer than the
// resampler's read, its objective, determinism across thread counts and shards.
#include <OpenImageIO/imageio.h>
#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "cider/capture.h"
#include "cider/error.h"
#include "cider/eval/texel_map.h"
#include "cider/integrator.h"
#include "cider/rig.h"
#include "cider/eval/pipeline.h"
#include "cider/eval/refine.h"
#include "cider/fit/surface.h"
#include "test_util.h"

using namespace cider;
using namespace cider::eval;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// A 4 cm plane facing up at the rig's centre, UV-mapped u along x, v along z, with 32 texels
// per UV unit (1.25 mm each). Two BRDFs and two normals (tilted +-15 deg towards u)
// alternate in stripes one texel wide along u, each texel centre at one of the two (the BRDF
// blends between them by a smoothstep of a sine, the normal map bilinearly): period 2.5 mm, 3.5 pixels of the small rig's
// 128 x 96 cameras at 0.5 m (fx 700: 0.71 mm a pixel), so one stripe (1.75 pixels) is
// narrower than the resampler's read (2 x 2 pixels bilinear over one-pixel boxes, about 3
// pixels wide): every sample mixes both stripes.
constexpr int kAtlas = 32;
constexpr double kTiltDeg = 15;

struct Stripes {
  fs::path dir;
  std::string scene, rig;
};

const Stripes& stripes() {
  static Stripes s = [] {
    Stripes x;
    x.dir = test::temp_dir("refine");
    Mesh plane = test::plane_mesh(0.04, 0.05);
    plane.uvs = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
    x.scene = (x.dir / "stripes.gltf").string();
    auto lobe = [](double albedo, double n) {
      const double c = std::pow(albedo * (n + 2) / (2 * test::kPi), 1.0 / n);
      return json{{"C", {-c, -c, c}}, {"n", n}};
    };
    const json material = {
        {"rho_d", {0.6, 0.35, 0.2}},
        {"lobes", {lobe(0.3, 12)}},
        {"field", {{"type", "uv_waves"}, {"frequency", {kAtlas / 2, 0}}, {"phase", {0, 0.25}}, {"sharpness", 1},
                   {"alt", {{"rho_d", {0.15, 0.3, 0.55}}, {"lobes", {lobe(0.4, 40)}}}}}}};
    test::write_gltf(x.scene, {plane}, {material});
    // The normal map: one column per texel, +-15 deg alternating (at texel centres exactly).
    const int W = kAtlas, H = 2;
    std::vector<uint16_t> px(size_t(W) * H * 3);
    for (int j = 0; j < H; ++j)
      for (int i = 0; i < W; ++i) {
        const double a = (i % 2 ? 1 : -1) * kTiltDeg * test::kPi / 180;
        const Vec3 n(std::sin(a), 0, std::cos(a));
        for (int c = 0; c < 3; ++c) px[3 * (size_t(j) * W + i) + c] = uint16_t(std::lround((n[c] * 0.5 + 0.5) * 65535));
      }
    const std::string png = (x.dir / "tilts.png").string();
    auto out = OIIO::ImageOutput::create(png);
    EXPECT_TRUE(out && out->open(png, OIIO::ImageSpec(W, H, 3, OIIO::TypeDesc::UINT16)));
    EXPECT_TRUE(out->write_image(OIIO::TypeDesc::UINT16, px.data()) && out->close());
    json g = json::parse(std::ifstream(x.scene));
    g["images"] = {{{"uri", "tilts.png"}}};
    g["textures"] = {{{"source", 0}, {"sampler", 0}}};
    g["samplers"] = {{{"wrapS", 33071}, {"wrapT", 33071}}};
    g["materials"][0]["normalTexture"] = {{"index", 0}};
    std::ofstream(x.scene) << g.dump(1);
    json rig = test::small_rig_json();  // 3 turntable angles x 3 cameras, 10 lamps, 128 x 96
    x.rig = (x.dir / "rig.json").string();
    std::ofstream(x.rig) << rig.dump(2);
    return x;
  }();
  return s;
}

PipelineOptions stripes_options(const fs::path& out) {
  PipelineOptions o;
  o.scene = stripes().scene;
  o.rig = stripes().rig;
  o.out_dir = out.string();
  o.methods = {MethodSpec::parse("lm+normals"), MethodSpec::parse("lm+normals+refine")};  // paper preset: 1 lobe
  o.cameras = "true";
  o.atlas = kAtlas;
  o.tile_texels = 64;
  o.plots = false;
  o.progress = false;
  return o;
}

std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? NAN : v[v.size() / 2];
}

const fs::path& stripes_run() {
  static fs::path out = [] {
    fs::path o = stripes().dir / "run_whole";
    run_pipeline(stripes_options(o));
    return o;
  }();
  return out;
}

// Per-texel errors of a fit of the stripes against their truth (texel column i: BRDF and tilt
// of stripe i mod 2): rho_d's mean absolute error over the channels and the normal's angle.
struct TexelErrors {
  std::vector<double> rho, normal;
};
TexelErrors stripe_errors(const fs::path& fit_dir, const fit::SamplesFile& sf) {
  const fit::SurfaceFit f = fit::read_surface_fit(fit_dir.string());
  const std::vector<Vec3> truth = true_normals(sf);
  const Vec3 rho[2] = {{0.15, 0.3, 0.55}, {0.6, 0.35, 0.2}};  // even columns: the alt BRDF
  TexelErrors e;
  for (size_t i = 0; i < f.texels.size(); ++i) {
    if (!fit::has_fit(f.texels[i].status)) continue;
    const int column = int(std::lround(sf.texels[i].uv[0] * kAtlas - 0.5));
    const Vec3& r = rho[column % 2];
    const fit::Params& p = f.texels[i].params;
    e.rho.push_back((std::abs(p.rho_d.x - r.x) + std::abs(p.rho_d.y - r.y) + std::abs(p.rho_d.z - r.z)) / 3);
    const double c = std::clamp(glm::dot(fitted_normal(sf.texels[i], p), truth[i]), -1.0, 1.0);
    e.normal.push_back(std::acos(c) * 180 / test::kPi);
  }
  return e;
}

// The settings of the per-texel fit in fit_dir with the refinement on (its defaults).
fit::FitSettings refine_settings(const fs::path& fit_dir) {
  fit::FitSettings s = fit::FitSettings::from_json(fit::read_surface_fit(fit_dir.string()).info.at("settings"), "fit.json");
  s.refine.enabled = true;
  return s;
}

}  // namespace

// The point-sample fit reads each sample as the value at its texel: the stripes' normals
// average towards the mesh's and their BRDFs mix. Fitting the reads of the pixels (+refine,
// its defaults) recovers part of them. Measured (this build): median normal error 7.0 -> 3.6
// deg, median rho_d error 0.068 -> 0.036. Asserted: the point fit keeps over a third of the
// 15 deg tilt as error and a rho_d error above 0.05 (a sixth of the two stripes'
// difference); the refinement's normal error and rho_d error are each below 0.7 of the point
// fit's.
// The BRDF's smoothstep between the stripes is sharper than the maps' bilinear blend, so the
// pixels' best fit is not the texel centres' truth: pushed further, the refinement overshoots
// the stripes' contrast.
TEST(Refine, RecoversStripesNarrowerThanTheReadKernel) {
  const fs::path& out = stripes_run();
  const fit::SamplesFile sf = fit::read_samples((out / "samples.bin").string());
  const TexelErrors point = stripe_errors(out / "fit-lm+normals", sf), fine = stripe_errors(out / "fit-lm+normals+refine", sf);
  ASSERT_GT(point.normal.size(), 200u);
  const double pn = median(point.normal), rn = median(fine.normal), pr = median(point.rho), rr = median(fine.rho);
  std::fprintf(stderr, "stripes: median normal error %.2f -> %.2f deg, rho_d error %.4f -> %.4f\n", pn, rn, pr, rr);
  EXPECT_GT(pn, kTiltDeg / 3);  // not recovered by the point-sample fit
  EXPECT_GT(pr, 0.05);
  EXPECT_LT(rn, 0.7 * pn);
  EXPECT_LT(rr, 0.7 * pr);
}

// The refinement keeps an iteration only when the objective fell: its record never rises,
// and the objective recomputed from the written fits is no higher than the base fit's.
TEST(Refine, NeverRaisesItsObjective) {
  const fs::path& out = stripes_run();
  const json info = json::parse(slurp(out / "fit-lm+normals+refine" / "fit.json"));
  const std::vector<double> history = info.at("refine").at("objective").get<std::vector<double>>();
  ASSERT_GE(history.size(), 2u);
  for (size_t i = 1; i < history.size(); ++i) EXPECT_LE(history[i], history[i - 1]) << "iteration " << i;
  const std::string capture = (out / "capture").string(), samples = (out / "samples.bin").string();
  const int q = info["settings"]["refine"]["quadrature"].get<int>();
  const double base = refine_objective(capture, samples, (out / "fit-lm+normals").string(), q).total;
  const double refined = refine_objective(capture, samples, (out / "fit-lm+normals+refine").string(), q).total;
  EXPECT_DOUBLE_EQ(base, history.front());
  EXPECT_DOUBLE_EQ(refined, history.back());
  std::fprintf(stderr, "objective %.6g -> %.6g\n", base, refined);
  EXPECT_LT(refined, 0.6 * base);  // measured: 0.46
}

// A study's start (RefineOptions::start_from, cider refine --start-from): the refinement of
// the per-texel fit started from the refined fit's parameters begins at that fit's objective
// exactly, never rises above it, records the start's config_hash in its settings (so the
// evaluation's check of the config_hash holds and the result is told apart from a plain
// refinement), and a start of other texels is refused naming it.
TEST(Refine, StartsFromAnotherFitOfTheSameTexels) {
  const fs::path& out = stripes_run();
  const fs::path dir = test::temp_dir("refine_start");
  const std::string capture = (out / "capture").string(), samples = (out / "samples.bin").string();
  const fs::path base = out / "fit-lm+normals", refined = out / "fit-lm+normals+refine";
  fit::FitSettings s = refine_settings(base);
  s.refine.iterations = 1;
  s.refine.joint_iterations = 0;
  RefineOptions o;
  o.progress = false;
  o.start_from = refined.string();
  const RefineSummary r = refine_fit(capture, samples, base.string(), (dir / "fit").string(), s, o);
  const int q = s.refine.quadrature;
  EXPECT_DOUBLE_EQ(r.objective.front(), refine_objective(capture, samples, refined.string(), q).total);
  EXPECT_LE(r.objective.back(), r.objective.front());
  EXPECT_LT(r.objective.front(), 0.7 * refine_objective(capture, samples, base.string(), q).total);
  const json info = json::parse(slurp(dir / "fit" / "fit.json"));
  const json refined_info = json::parse(slurp(refined / "fit.json"));
  EXPECT_EQ(info["settings"]["refine"]["start_from"], refined_info["config_hash"]);
  EXPECT_EQ(fit::FitSettings::from_json(info["settings"], "fit.json").refine.start_from,
            refined_info["config_hash"].get<std::string>());
  EXPECT_GT(info["refine"]["start_from"]["texels"].get<size_t>(), 200u);
  const fit::SamplesFile sf = fit::read_samples(samples);
  EXPECT_EQ(info["config_hash"].get<std::string>(), fit::fit_config_hash(info["settings"], sf.content_hash));
  s.refine.start_from.clear();
  EXPECT_NE(info["config_hash"].get<std::string>(), fit::fit_config_hash(s.to_json(), sf.content_hash));
  // Settings that name another start than the folder given are refused.
  fit::FitSettings named = s;
  named.refine.start_from = "0123456789abcdef";
  try {
    refine_fit(capture, samples, base.string(), (dir / "fit3").string(), named, o);
    ADD_FAILURE() << "settings naming another start were accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("settings name the start 0123456789abcdef"), std::string::npos) << e.what();
  }
  // A start of other texels: a fit whose rows are another surface's.
  fs::copy(base, dir / "other", fs::copy_options::recursive);
  {
    std::vector<std::string> rows;
    std::ifstream in(dir / "other" / "texels.csv");
    for (std::string line; std::getline(in, line);) rows.push_back(line);
    std::ofstream csv(dir / "other" / "texels.csv", std::ios::trunc);
    for (size_t i = 0; i + 1 < rows.size(); ++i) csv << rows[i] << "\n";  // one texel fewer
    json fj = json::parse(slurp(dir / "other" / "fit.json"));
    fj.erase("files");
    fj["texels"] = fj["texels"].get<size_t>() - 1;
    std::ofstream(dir / "other" / "fit.json") << fj.dump(2);
  }
  o.start_from = (dir / "other").string();
  try {
    refine_fit(capture, samples, base.string(), (dir / "fit2").string(), s, o);
    ADD_FAILURE() << "a start of other texels was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("other"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("same texels"), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
}

// The pixel sweeps' Jacobian: its analytic BRDF columns (diffuse and lobe parameters through
// the fitter's derivatives, the shading frames held) against central differences of the same
// block residuals, on texels whose lobe is free.
TEST(Refine, PixelBlockJacobianMatchesFiniteDifferences) {
  const fs::path& out = stripes_run();
  const fit::FitSettings s = refine_settings(out / "fit-lm+normals");
  const auto checks = check_block_jacobians((out / "capture").string(), (out / "samples.bin").string(),
                                            (out / "fit-lm+normals").string(), s, 40);
  ASSERT_EQ(checks.size(), 40u);
  int with_lobe = 0;
  double worst = 0;
  for (const auto& c : checks) {
    ASSERT_GT(c.max_entry, 0) << "texel " << c.texel;
    EXPECT_LT(c.max_error, 1e-5 * c.max_entry) << "texel " << c.texel;
    worst = std::max(worst, c.max_error / c.max_entry);
    with_lobe += c.free_columns > 3;
  }
  std::fprintf(stderr, "block Jacobians of 40 texels (%d with a free lobe): worst |analytic - numeric| %.2e of the largest entry\n",
               with_lobe, worst);
  EXPECT_GE(with_lobe, 10);  // measured: 16 of the 40
}

// The joint step's J, every texel's block joined into one operator (columns stored per
// texel in compressed layouts): J v for a random v against central differences of the whole
// model's training residuals along v, which couple neighbouring texels through the pixels they
// share; and J^T as J's adjoint.
TEST(Refine, JointJacobianMatchesDirectionalDifferences) {
  const fs::path& out = stripes_run();
  const fit::FitSettings s = refine_settings(out / "fit-lm+normals");
  const JointJacobianCheck c = check_joint_jacobian((out / "capture").string(), (out / "samples.bin").string(),
                                                    (out / "fit-lm+normals").string(), s);
  std::fprintf(stderr, "joint Jacobian: %zu unknowns, %zu rows: |J v - central difference| %.2e relative, adjoint %.2e\n",
               c.unknowns, c.rows, c.relative_error, c.adjoint_error);
  ASSERT_GT(c.unknowns, 1000u);
  ASSERT_GT(c.rows, 10000u);
  EXPECT_LT(c.relative_error, 1e-4);  // float storage and the normal columns' forward differences
  EXPECT_LT(c.adjoint_error, 1e-10);
}

// One thread or two: the same refined texels.csv, byte for byte.
TEST(Refine, ResultsDoNotDependOnTheThreadCount) {
  const fs::path& out = stripes_run();
  const fit::FitSettings s = refine_settings(out / "fit-lm+normals");
  const fs::path one = stripes().dir / "refine_1_thread";
  {
    tbb::global_control limit(tbb::global_control::max_allowed_parallelism, 1);
    refine_fit((out / "capture").string(), (out / "samples.bin").string(), (out / "fit-lm+normals").string(),
               one.string(), s, {.force = false, .progress = false, .start_from = {}});
  }
  EXPECT_TRUE(slurp(one / "texels.csv") == slurp(out / "fit-lm+normals+refine" / "texels.csv"));
  // A second refinement into a finished folder needs --force; a base of other settings is refused.
  EXPECT_THROW(refine_fit((out / "capture").string(), (out / "samples.bin").string(),
                          (out / "fit-lm+normals").string(), one.string(), s, {.force = false, .progress = false, .start_from = {}}),
               Error);
  fit::FitSettings other = s;
  other.lm.max_iterations += 1;
  EXPECT_THROW(refine_fit((out / "capture").string(), (out / "samples.bin").string(),
                          (out / "fit-lm+normals").string(), (stripes().dir / "refine_other").string(), other,
                          {.force = false, .progress = false, .start_from = {}}),
               Error);
}

// The per-texel fits in shards, merged: the merge refines, and the result is the unsharded run's.
TEST(Refine, ShardedFitsRefineAsOneProcess) {
  const fs::path& whole = stripes_run();
  const fs::path sharded = stripes().dir / "run_shard";  // as long a name: the samples record the capture's path
  auto run = [&](const std::string& until, Shard shard) {
    PipelineOptions o = stripes_options(sharded);
    o.until = until;
    o.shard = shard;
    return run_pipeline(o);
  };
  run("resample", {});
  for (size_t i : {1, 0}) run("fit", {i, 2});
  EXPECT_FALSE(fs::exists(sharded / "fit-lm+normals+refine" / "texels.csv"));
  run("fit", {});
  EXPECT_EQ(test::without_seconds(slurp(whole / "fit-lm+normals+refine" / "texels.csv")),
            test::without_seconds(slurp(sharded / "fit-lm+normals+refine" / "texels.csv")));
}

// +refine in a method list: parsed, and refused for the microfacet family.
TEST(Refine, MethodSuffix) {
  const MethodSpec m = MethodSpec::parse("mslm:fast+normals+share+refine");
  EXPECT_TRUE(m.refine);
  EXPECT_TRUE(m.share);
  EXPECT_EQ(m.base().name, "mslm:fast+normals+share");
  EXPECT_FALSE(m.base().refine);
  PipelineOptions o = stripes_options(stripes().dir / "unused");
  o.methods = {MethodSpec::parse("lm:fast+refine@microfacet")};
  EXPECT_THROW(o.validate("test"), Error);
  fit::FitSettings s = fit::preset("fast", fit::Method::LM);
  s.refine.enabled = true;
  EXPECT_THROW(fit::fit_samples_file("unused.bin", s, {.out_dir = (stripes().dir / "unused").string()}), Error);
}

// The model's reads of view 0 against the renderer's re-render of the same maps (spp camera
// samples a pixel from seed): relative RMS and mean difference over the reads' values.
struct ReadAgreement {
  double rel_rms = 0, rel_mean = 0;
  size_t n = 0;
};
ReadAgreement reads_against_render(int quadrature, int spp, uint64_t seed) {
  const fs::path& out = stripes_run();
  const std::string capture = (out / "capture").string(), samples = (out / "samples.bin").string(),
                    fit_dir = (out / "fit-lm+normals").string();
  const std::vector<SampleRead> reads = sample_reads(capture, samples, fit_dir, quadrature);
  const json manifest = load_manifest(capture);
  const Rig rig = Rig::from_json(manifest.at("rig"), "manifest");
  const auto scene = Scene::load_gltf((out / "capture" / manifest["scene"]["file"].get<std::string>()).string());
  const fit::SamplesFile sf = fit::read_samples(samples);
  const fit::SurfaceFit fit = fit::read_surface_fit(fit_dir);
  const TexelMap map(sf, fitted_shading(sf, fit), TexelFilter::Bilinear);
  RenderSettings rs = rig.render;
  rs.spp = spp;
  rs.seed = seed;
  rs.ground_truth = false;
  const Integrator integrator(*scene, rs, &map);
  const json& view = manifest["views"][0];
  const PinholeCamera cam = camera_from_view(view, "manifest");
  const std::vector<Lamp> lamps = rig.lamps(view["turntable"].get<int>());
  const ViewResult rendered = integrator.render_view(cam, lamps, uint64_t(view["view"].get<int>()));
  double diff2 = 0, ref2 = 0, diff = 0, ref = 0;
  size_t n = 0;
  for (const SampleRead& r : reads) {
    const json& c = manifest["captures"][r.capture];
    if (c["view"].get<int>() != view["view"].get<int>()) continue;
    const Vec3 lp(c["lamp_position_world_m"][0].get<double>(), c["lamp_position_world_m"][1].get<double>(),
                  c["lamp_position_world_m"][2].get<double>());
    size_t li = lamps.size();
    for (size_t l = 0; l < lamps.size(); ++l)
      if (glm::length(lamps[l].position - lp) < 1e-9) li = l;
    EXPECT_LT(li, lamps.size());
    if (li == lamps.size()) continue;
    const fit::TexelRecord& t = sf.texels[r.texel];
    const Vec3 pos(t.position[0], t.position[1], t.position[2]), nrm(t.normal[0], t.normal[1], t.normal[2]);
    const auto px = cam.project(pos);
    EXPECT_TRUE(px);
    if (!px) continue;
    const Vec3 d = lp - pos;
    const double scale = glm::dot(d, d) / (lamps[li].intensity * glm::dot(glm::normalize(d), glm::normalize(nrm)));
    const int x0 = int(std::floor(px->x)), y0 = int(std::floor(px->y));
    const double fx = px->x - x0, fy = px->y - y0;
    const Image& img = rendered.images[li];
    for (int ch = 0; ch < 3; ++ch) {
      double v = 0;
      for (int k = 0; k < 4; ++k) {
        const int x = x0 + (k & 1), y = y0 + (k >> 1);
        v += ((k & 1) ? fx : 1 - fx) * ((k >> 1) ? fy : 1 - fy) * img.rgb[3 * (size_t(y) * img.width + x) + ch];
      }
      v *= scale;
      diff2 += (r.model[ch] - v) * (r.model[ch] - v);
      ref2 += v * v;
      diff += r.model[ch] - v;
      ref += v;
      ++n;
    }
  }
  return {std::sqrt(diff2 / ref2), diff / ref, n};
}

// The refinement's forward model is the renderer's. With a quadrature (8 x 8 points per
// pixel) each sample's modelled read equals the bilinear read of the view re-rendered with the
// same texel maps (TexelMap, bilinear) at 64 samples per pixel (8 x 8 jittered strata) within
// the two quadratures' difference: measured RMS difference 0.57% of the reads' RMS (median
// 0.04%, the tail at the plane's edges), mean -0.15%; 2 x 2 points give 1.95% (median 0.27%),
// the order of the capture's own 4 jittered samples' deviation from the box integral.
TEST(Refine, ModelReadsAreTheRenderersReads) {
  const ReadAgreement q8 = reads_against_render(8, 64, 99);
  std::fprintf(stderr, "model reads (8 x 8 points) against the re-render's (64 spp), %zu values: RMS difference %.4f, mean %.5f\n",
               q8.n, q8.rel_rms, q8.rel_mean);
  ASSERT_GT(q8.n, 1000u);
  EXPECT_LT(q8.rel_rms, 0.01);
  EXPECT_LT(std::abs(q8.rel_mean), 0.003);
}

TEST(Refine, CaptureRaysReproduceTheRenderersPixels) {
  // Quadrature 0 casts the capture's own camera rays: the model's pixel is the renderer's
  // pixel of the same maps at the capture's spp and seed, up to float storage of the points.
  const json manifest = load_manifest((stripes_run() / "capture").string());
  const Rig rig = Rig::from_json(manifest.at("rig"), "manifest");
  const ReadAgreement own = reads_against_render(0, rig.render.spp, rig.render.seed);
  std::fprintf(stderr, "model reads (the capture's rays) against the re-render's (%d spp, seed %llu), %zu values: RMS %.2e, mean %.2e\n",
               rig.render.spp, (unsigned long long)rig.render.seed, own.n, own.rel_rms, own.rel_mean);
  ASSERT_GT(own.n, 1000u);
  EXPECT_LT(own.rel_rms, 1e-4);
  // Another seed's rays are another estimate of the box: they differ by the sampling error.
  const ReadAgreement other = reads_against_render(0, rig.render.spp, rig.render.seed + 1);
  EXPECT_GT(other.rel_rms, 100 * own.rel_rms);
}
