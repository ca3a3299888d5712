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

#include "cider/error.h"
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

// Per-texel errors of an eval folder (texel_errors.csv): rho_d's absolute and the normal's
// angular error, over the texels scored.
struct TexelErrors {
  std::vector<double> rho, normal;
};
TexelErrors texel_errors(const fs::path& eval_dir) {
  std::ifstream f(eval_dir / "texel_errors.csv");
  std::string line;
  std::getline(f, line);
  std::vector<std::string> names;
  std::stringstream hs(line);
  for (std::string c; std::getline(hs, c, ',');) names.push_back(c);
  const auto col = [&](const std::string& n) { return size_t(std::find(names.begin(), names.end(), n) - names.begin()); };
  const size_t rho = col("rho_abs_error"), normal = col("normal_error_deg");
  TexelErrors e;
  while (std::getline(f, line)) {
    std::vector<std::string> v;
    std::stringstream ls(line);
    for (std::string c; std::getline(ls, c, ',');) v.push_back(c);
    if (v.size() <= std::max(rho, normal) || v[rho].empty() || v[normal].empty()) continue;
    e.rho.push_back(std::stod(v[rho]));
    e.normal.push_back(std::stod(v[normal]));
  }
  return e;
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

}  // namespace

// The point-sample fit reads each sample as the value at its texel: the stripes' normals
// average towards the mesh's and their BRDFs mix. Fitting the reads of the pixels recovers
// them. Measured (this build): median normal error 6.9 -> 2.1 deg, median rho_d error 0.069
// -> 0.044, held-out PSNR +2.2 dB (the texel grid's ceiling here is 33 dB: the BRDF's
// smoothstep between the stripes is no bilinear blend). Asserted: the point fit keeps over a
// third of the tilt as error; the refinement's normal error is below 0.4 of it, its rho_d
// error below 0.75, and held-out PSNR 1.5 dB higher.
TEST(Refine, RecoversStripesNarrowerThanTheReadKernel) {
  const fs::path& out = stripes_run();
  const TexelErrors point = texel_errors(out / "eval-lm+normals"), refined = texel_errors(out / "eval-lm+normals+refine");
  ASSERT_GT(point.normal.size(), 200u);
  ASSERT_EQ(point.normal.size(), refined.normal.size());
  const double pn = median(point.normal), rn = median(refined.normal), pr = median(point.rho), rr = median(refined.rho);
  const json pe = json::parse(slurp(out / "eval-lm+normals" / "eval.json"))["summary"];
  const json re = json::parse(slurp(out / "eval-lm+normals+refine" / "eval.json"))["summary"];
  std::fprintf(stderr,
               "stripes: median normal error %.2f -> %.2f deg, rho_d error %.4f -> %.4f; PSNR train %.2f -> %.2f, "
               "held-out %.2f -> %.2f dB\n",
               pn, rn, pr, rr, pe["psnr_train_db"].get<double>(), re["psnr_train_db"].get<double>(),
               pe["psnr_heldout_db"].get<double>(), re["psnr_heldout_db"].get<double>());
  EXPECT_GT(pn, kTiltDeg / 3);  // not recovered by the point-sample fit
  EXPECT_LT(rn, 0.4 * pn);
  EXPECT_LT(rr, 0.75 * pr);
  EXPECT_GT(re["psnr_heldout_db"].get<double>(), pe["psnr_heldout_db"].get<double>() + 1.5);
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
  const double base = refine_objective(capture, samples, (out / "fit-lm+normals").string(), q);
  const double refined = refine_objective(capture, samples, (out / "fit-lm+normals+refine").string(), q);
  EXPECT_DOUBLE_EQ(base, history.front());
  EXPECT_DOUBLE_EQ(refined, history.back());
  EXPECT_LT(refined, 0.5 * base);
}

// One thread or two: the same refined texels.csv, byte for byte.
TEST(Refine, ResultsDoNotDependOnTheThreadCount) {
  const fs::path& out = stripes_run();
  const fit::SurfaceFit base = fit::read_surface_fit((out / "fit-lm+normals").string());
  fit::FitSettings s = fit::FitSettings::from_json(base.info.at("settings"), "fit.json");
  s.refine.enabled = true;
  const fs::path one = stripes().dir / "refine_1_thread";
  {
    tbb::global_control limit(tbb::global_control::max_allowed_parallelism, 1);
    refine_fit((out / "capture").string(), (out / "samples.bin").string(), (out / "fit-lm+normals").string(),
               one.string(), s, {.force = false, .progress = false});
  }
  EXPECT_TRUE(slurp(one / "texels.csv") == slurp(out / "fit-lm+normals+refine" / "texels.csv"));
  // A second refinement into a finished folder needs --force; a base of other settings is refused.
  EXPECT_THROW(refine_fit((out / "capture").string(), (out / "samples.bin").string(),
                          (out / "fit-lm+normals").string(), one.string(), s, {.force = false, .progress = false}),
               Error);
  fit::FitSettings other = s;
  other.lm.max_iterations += 1;
  EXPECT_THROW(refine_fit((out / "capture").string(), (out / "samples.bin").string(),
                          (out / "fit-lm+normals").string(), (stripes().dir / "refine_other").string(), other,
                          {.force = false, .progress = false}),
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
