// The LDR sensor and its calibration: the response curve recovered from brackets against
// the true one, HDR merging against the true radiance, white balance from the colour chart
// against the true gains.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include <fstream>
#include <map>

#include "cider/capture.h"
#include "cider/error.h"
#include "cider/fit/samples_file.h"
#include "cider/resample.h"
#include "cider/rig.h"
#include "cider/hdr.h"
#include "cider/ldr.h"
#include "test_util.h"

using namespace cider;

namespace {

// A synthetic radiance image spanning four decades (what a glossy object under a point lamp
// shows: dark diffuse, bright highlights), interleaved RGB.
std::vector<float> radiance_ramp(int w, int h, uint64_t seed) {
  std::mt19937_64 g(seed);
  std::uniform_real_distribution<double> U(0, 1);
  std::vector<float> rgb(size_t(w) * h * 3);
  for (size_t i = 0; i < rgb.size(); ++i) rgb[i] = float(std::pow(10.0, -2.5 + 4.0 * U(g)));
  return rgb;
}

// noisy = false: a full well so deep and no read noise that only quantisation remains.
LdrSensor sensor(int bits, bool noisy) {
  LdrSensor s;
  s.enabled = true;
  s.bits = bits;
  s.exposures = {1.0 / 64, 1.0 / 16, 1.0 / 4, 1.0, 4.0};
  s.white_radiance = 1.0;
  s.full_well_e = noisy ? 20000 : 1e12;
  s.read_noise_e = noisy ? 5 : 0;
  s.camera_gains = {Vec3(1.1, 1.0, 0.8)};
  return s;
}

// Recovers the camera's response from `pixels` pixels of the brackets, the three channels
// pooled (the sensor has one response curve; each channel's pixels are separate unknowns).
std::array<RecoveredResponse, 3> recover(const LdrSensor& s, const std::vector<std::vector<uint16_t>>& br, size_t pixels) {
  std::vector<std::vector<uint16_t>> codes(br.size());
  for (size_t j = 0; j < br.size(); ++j) codes[j].assign(br[j].begin(), br[j].begin() + 3 * pixels);
  RecoveredResponse r = recover_response(codes, s.exposures, s.bits);
  return {r, r, r};
}

// One bracket of `L` through the sensor (camera 0), exposure by exposure.
std::vector<std::vector<uint16_t>> bracket(const LdrSensor& s, const std::vector<float>& L, uint64_t key) {
  std::vector<std::vector<uint16_t>> br;
  for (size_t j = 0; j < s.exposures.size(); ++j) br.push_back(s.expose(L, 0, int(j), key));
  return br;
}

// The sensor's true response as a RecoveredResponse (g = ln f^-1), for every channel.
std::array<RecoveredResponse, 3> true_response(const LdrSensor& s) {
  RecoveredResponse r;
  r.bits = s.bits;
  for (int z = 0; z <= s.max_code(); ++z) r.g.push_back(std::log(std::max(1e-12, s.response.inverse(double(z) / s.max_code()))));
  return {r, r, r};
}

}  // namespace

TEST(Ldr, ResponseCurveIsMonotoneAndInvertible) {
  ResponseCurve f;
  EXPECT_DOUBLE_EQ(f(0), 0);
  EXPECT_NEAR(f(1), 1, 1e-15);
  double prev = 0;
  for (int i = 1; i <= 1000; ++i) {
    const double x = i / 1000.0, y = f(x);
    EXPECT_GT(y, prev);
    EXPECT_NEAR(f.inverse(y), x, 1e-12);
    prev = y;
  }
}

TEST(Ldr, RecoveredResponseMatchesTheTrueCurve) {
  // The recovered f^-1 is known up to a scale per channel: compare shapes, normalised at
  // the code where the true x = 0.5, over codes whose true exposure is in [0.01, 0.95].
  for (bool noisy : {false, true})
  for (int bits : {8, 12}) {
    LdrSensor s = sensor(bits, noisy);
    const auto br = bracket(s, radiance_ramp(64, 64, 3), 1);
    // The channels share one pooled curve (recover), so one channel's shape is all of them.
    const std::vector<double> err = response_shape_errors(recover(s, br, 1500)[0], s.response);
    const double median = err[err.size() / 2], worst = err.back();
    std::fprintf(stderr, "%d-bit, %s: recovered response over x in [0.01, 0.95]: median rel. error %.4f, worst %.4f\n",
                 bits, noisy ? "noisy" : "noise-free", median, worst);
    // Noise-free: only quantisation (an 8-bit code spans ~1% of exposure at x = 0.01). With
    // shot and read noise the smoothed least squares still holds the shape to a few %.
    EXPECT_LT(median, noisy ? 0.006 : 0.002) << bits;
    EXPECT_LT(worst, noisy ? 0.02 : 0.015) << bits;
  }
}

TEST(Ldr, MergedBracketsAndChartGainsRecoverRadiance) {
  for (bool noisy : {false, true})
  for (int bits : {8, 12}) {
    LdrSensor s = sensor(bits, noisy);
    const int W = 64, H = 64;
    const std::vector<float> L = radiance_ramp(W, H, 5);
    const auto br = bracket(s, L, 2);
    auto rec = recover(s, br, 1500);
    MergedImage m = merge_brackets(br, s.exposures, rec, W, H);
    // White balance: a chart's patches at a known irradiance, through the same camera.
    const auto& rho = color_chart_reflectance_table();
    ASSERT_EQ(rho.size(), 24u);
    const double E = 2.0;  // W m^-2 at the chart
    // Each patch covers 256 pixels, as a chart filling part of an image would; its value
    // is the mean of their merged values.
    const int per_patch = 256;
    std::vector<float> chart;
    std::vector<Vec3> expected;
    for (const Vec3& r : rho) {
      expected.push_back(r * E / test::kPi);
      for (int k = 0; k < per_patch; ++k)
        for (int c = 0; c < 3; ++c) chart.push_back(float(r[c] * E / test::kPi));
    }
    MergedImage cm = merge_brackets(bracket(s, chart, 3), s.exposures, rec, per_patch, 24);
    std::vector<Vec3> measured;
    for (int p = 0; p < 24; ++p) {
      Vec3 mean(0.0);
      for (int k = 0; k < per_patch; ++k)
        for (int c = 0; c < 3; ++c) mean[c] += cm.rgb[3 * (size_t(p) * per_patch + k) + c] / per_patch;
      measured.push_back(mean);
    }
    const Vec3 G = chart_gains(measured, expected);
    // The gains' ratios are the camera's colour gains (the response's free scale is shared
    // by a channel's image and chart); radiance = M / G.
    const Vec3 g = s.gains(0);
    std::fprintf(stderr, "%d-bit, %s: white balance ratios r/g %.4f (true %.4f), b/g %.4f (true %.4f)\n", bits,
                 noisy ? "noisy" : "noise-free", G.x / G.y, g.x / g.y, G.z / G.y, g.z / g.y);
    EXPECT_NEAR((G.x / G.y) / (g.x / g.y), 1.0, 0.005) << bits;
    EXPECT_NEAR((G.z / G.y) / (g.z / g.y), 1.0, 0.005) << bits;
    // Against the truth, and (to separate calibration error from the sensor's own noise)
    // against the same brackets merged with the true response and gains.
    MergedImage mi = merge_brackets(br, s.exposures, true_response(s), W, H);
    std::vector<double> rel, cal;
    for (size_t i = 0; i < L.size(); ++i) {
      const double x = L[i] * g[int(i % 3)];  // exposure at t = 1
      if (x * s.exposures.back() < 0.02 || x * s.exposures.front() > 0.9) continue;  // outside the bracket
      const double got = m.rgb[i] / G[int(i % 3)];
      rel.push_back(std::abs(got / L[i] - 1));
      const double ideal_L = mi.rgb[i] * s.white_radiance / g[int(i % 3)];
      cal.push_back(std::abs(got / ideal_L - 1));
    }
    std::sort(rel.begin(), rel.end());
    std::sort(cal.begin(), cal.end());
    const double median = rel[rel.size() / 2], p90 = rel[rel.size() * 9 / 10], cal_median = cal[cal.size() / 2];
    std::fprintf(stderr,
                 "%d-bit, %s: radiance after merge + white balance: median rel. error %.4f (p90 %.4f); against the "
                 "ideal calibration of the same brackets %.4f\n",
                 bits, noisy ? "noisy" : "noise-free", median, p90, cal_median);
    EXPECT_LT(cal_median, 0.01) << bits;
    if (!noisy) {
      EXPECT_LT(median, bits == 8 ? 0.005 : 0.001) << bits;
    }
    EXPECT_EQ(m.saturated, 0u);
  }
}

TEST(Ldr, SaturatedEverywhereIsCountedNotInvented) {
  LdrSensor s = sensor(8, false);
  const std::vector<float> L(3 * 4, 1e6f);  // far beyond the shortest exposure
  MergedImage m = merge_brackets(bracket(s, L, 4), s.exposures, true_response(s), 4, 1);
  EXPECT_EQ(m.saturated, 12u);
  for (float v : m.rgb) EXPECT_TRUE(std::isfinite(v));
}

TEST(Ldr, PngCodesRoundTripAndBadFilesAreErrors) {
  const auto dir = test::temp_dir("ldr_png");
  std::vector<uint16_t> codes(2 * 3 * 3);
  for (size_t i = 0; i < codes.size(); ++i) codes[i] = uint16_t(i * 200);
  write_png_codes((dir / "a.png").string(), 2, 3, codes, 12);
  int w, h;
  EXPECT_EQ(read_png_codes((dir / "a.png").string(), w, h), codes);
  EXPECT_EQ(w, 2);
  EXPECT_EQ(h, 3);
  EXPECT_THROW(read_png_codes((dir / "missing.png").string(), w, h), Error);
  nlohmann::json bad = {{"bits", 10}};
  EXPECT_THROW(LdrSensor::from_json(bad, "rig.json"), Error);
  EXPECT_THROW(LdrSensor::from_json({{"exposures", {1.0, 0.5}}}, "rig.json"), Error);
}

// The whole sensor path on a tiny capture: LDR brackets with wrong colour gains per camera
// and noise, calibrated (response, gains from the chart, merge), then resampled; against the
// same capture resampled from its true linear radiance.
TEST(Ldr, CalibratedCaptureResamplesCloseToTheTrueRadiance) {
  const auto dir = test::temp_dir("ldr_capture");
  Mesh ball = test::uv_sphere_mesh({0, 0.05, 0}, 0.03, 48, 96);
  const double c = std::pow(0.3 * 7 / (2 * test::kPi), 1.0 / 5);
  nlohmann::json mat = {{"rho_d", {0.55, 0.35, 0.2}}, {"lobes", {{{"C", {-c, -c, c}}, {"n", 5.0}}}}};
  test::write_gltf(dir / "ball.gltf", {ball}, {mat});
  nlohmann::json j = test::default_rig_json();
  j.erase("calibration_target");
  j["turntable"]["angles_deg"] = {0, 180};
  j["cameras"]["elevations_deg"] = {15, 50};
  j["cameras"]["intrinsics"] = {{"width", 128}, {"height", 96}, {"fx", 700}, {"fy", 700}, {"cx", 63.5}, {"cy", 47.5}};
  j["lamps"]["arm_angles_deg"] = {45, 225};
  j["lamps"]["elevations_deg"] = {10, 40, 70};
  j["held_out"] = nlohmann::json::array();
  j["ldr"] = {{"enabled", true}, {"bits", 8}, {"exposures", {1.0 / 16, 1.0 / 4, 1.0, 4.0}}, {"white_radiance", 1.0},
              {"full_well_e", 20000}, {"read_noise_e", 5}, {"camera_gains", {{1.15, 1.0, 0.75}, {0.9, 1.0, 1.2}}}};
  const std::string rig_path = (dir / "rig.json").string();
  std::ofstream(rig_path) << j.dump(2);
  const Rig rig = Rig::load(rig_path);
  CaptureOptions co;
  co.out_dir = (dir / "capture").string();
  co.progress = false;
  render_capture((dir / "ball.gltf").string(), rig, co);
  // Before calibration, resampling refuses (the measured images do not exist yet).
  ResampleOptions ro;
  ro.texels.atlas_resolution = 8;
  ro.progress = false;
  EXPECT_THROW(resample_capture(co.out_dir, (dir / "early.bin").string(), ro), Error);

  SensorCalibration s = calibrate_sensor(co.out_dir, false);
  ASSERT_EQ(s.cameras.size(), 2u);
  for (const auto& cam : s.cameras) {
    std::fprintf(stderr,
                 "camera %d: response shape error median %.4f (worst %.4f), gain ratio error %.4f, radiance median "
                 "rel. error %.4f, saturated %zu\n",
                 cam.camera, cam.response_median_error, cam.response_worst_error, cam.gain_ratio_error,
                 cam.radiance_median_error, cam.saturated);
    EXPECT_LT(cam.response_median_error, 0.01);
    EXPECT_LT(cam.gain_ratio_error, 0.01);
    EXPECT_LT(cam.radiance_median_error, 0.03);  // shot noise of the brackets included
  }
  resample_capture(co.out_dir, (dir / "ldr.bin").string(), ro);
  ro.true_radiance = true;
  resample_capture(co.out_dir, (dir / "true.bin").string(), ro);
  const fit::SamplesFile a = fit::read_samples((dir / "ldr.bin").string()), b = fit::read_samples((dir / "true.bin").string());
  ASSERT_EQ(a.texels.size(), b.texels.size());
  std::vector<double> rel;
  size_t matched = 0, total_true = 0;
  for (size_t t = 0; t < b.texels.size(); ++t) {
    std::map<uint32_t, const fit::SampleRecord*> by_capture;
    for (uint32_t k = 0; k < a.texels[t].count; ++k) by_capture[a.samples[a.texels[t].first + k].capture] = &a.samples[a.texels[t].first + k];
    for (uint32_t k = 0; k < b.texels[t].count; ++k) {
      const fit::SampleRecord& tr = b.samples[b.texels[t].first + k];
      ++total_true;
      auto it = by_capture.find(tr.capture);
      if (it == by_capture.end()) continue;
      ++matched;
      for (int q = 0; q < 3; ++q)
        if (tr.rgb[q] > 0.02) rel.push_back(std::abs(it->second->rgb[q] / tr.rgb[q] - 1));
    }
  }
  std::sort(rel.begin(), rel.end());
  const double median = rel[rel.size() / 2], p90 = rel[rel.size() * 9 / 10];
  std::fprintf(stderr, "LDR-calibrated reflectance against the true radiance's: median rel. difference %.4f, p90 %.4f; %zu of %zu samples kept\n",
               median, p90, matched, total_true);
  // The bound: 3% median, the brackets' shot noise (the merge of one pixel) dominating.
  EXPECT_LT(median, 0.03);
  EXPECT_GT(double(matched) / double(total_true), 0.95);
}
