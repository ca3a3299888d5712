#include "cider/hdr.h"

#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include "cider/capture.h"
#include "cider/error.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/progress.h"
#include "cider/image_io.h"

#include <chrono>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <unistd.h>

namespace cider {
namespace {
double hat(int z, int zmax) { return double(std::min(z, zmax - z)) + 1.0; }
}  // namespace

RecoveredResponse recover_response(const std::vector<std::vector<uint16_t>>& codes, const std::vector<double>& times,
                                   int bits, double lambda) {
  if (codes.size() != times.size() || codes.size() < 2) throw Error("response", "one code list per exposure, at least 2");
  const size_t n = codes[0].size();
  for (const auto& c : codes)
    if (c.size() != n) throw Error("response", "every exposure needs the same pixels");
  if (n == 0) throw Error("response", "no pixels to recover the response from");
  const int levels = 1 << bits, zmax = levels - 1;
  // g on K knots (every code for 8 bits; 256 knots, linearly interpolated, for 12 bits, so
  // that each knot sees as many observations at any bit depth).
  const int K = std::min(levels, 256);
  const double per_knot = double(K - 1) / zmax;
  // Unknowns: g at the knots, then ln E_i.
  const int unknowns = K + int(n);
  std::vector<Eigen::Triplet<double>> t;
  std::vector<double> rhs;
  int row = 0;
  for (size_t j = 0; j < codes.size(); ++j) {
    const double lt = std::log(times[j]);
    for (size_t i = 0; i < n; ++i) {
      const int z = codes[j][i];
      if (z > zmax) throw Error("response", "code " + std::to_string(z) + " exceeds " + std::to_string(bits) + " bits");
      // Clipped codes (0 and z_max) only bound the exposure: no equation.
      if (z == 0 || z == zmax) continue;
      const double w = hat(z, zmax) / (zmax / 255.0);
      const double u = z * per_knot;
      const int k0 = std::min(K - 2, int(u));
      const double f = u - k0;
      t.emplace_back(row, k0, w * (1 - f));
      t.emplace_back(row, k0 + 1, w * f);
      t.emplace_back(row, K + int(i), -w);
      rhs.push_back(w * lt);
      ++row;
    }
  }
  t.emplace_back(row, K / 2, 1.0);  // g(knot_mid) = 0: the free scale
  rhs.push_back(0.0);
  ++row;
  for (int k = 1; k < K - 1; ++k) {
    const double w = lambda * hat(k, K - 1);
    t.emplace_back(row, k - 1, w);
    t.emplace_back(row, k, -2 * w);
    t.emplace_back(row, k + 1, w);
    rhs.push_back(0.0);
    ++row;
  }
  Eigen::SparseMatrix<double> A(row, unknowns);
  A.setFromTriplets(t.begin(), t.end());
  Eigen::VectorXd b = Eigen::Map<Eigen::VectorXd>(rhs.data(), Eigen::Index(rhs.size()));
  Eigen::SparseMatrix<double> AtA = A.transpose() * A;
  Eigen::VectorXd Atb = A.transpose() * b;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> solver(AtA);
  if (solver.info() != Eigen::Success) throw Error("response", "the least-squares system is singular");
  Eigen::VectorXd x = solver.solve(Atb);
  if (solver.info() != Eigen::Success || !x.allFinite()) throw Error("response", "solving for the response failed");
  RecoveredResponse r;
  r.bits = bits;
  r.g.resize(size_t(levels));
  for (int z = 0; z < levels; ++z) {
    const double u = z * per_knot;
    const int k0 = std::min(K - 2, int(u));
    const double f = u - k0;
    r.g[size_t(z)] = (1 - f) * x[k0] + f * x[k0 + 1];
  }
  // Monotone by construction of the data, but the extrapolated ends (codes never seen)
  // may bend: enforce a non-decreasing curve so that merging never inverts an order.
  for (int z = 1; z < levels; ++z) r.g[size_t(z)] = std::max(r.g[size_t(z)], r.g[size_t(z - 1)]);
  return r;
}

std::vector<double> response_shape_errors(const RecoveredResponse& r, const ResponseCurve& truth) {
  const int zmax = (1 << r.bits) - 1, zref = int(std::lround(truth(0.5) * zmax));
  const double x_ref = truth.inverse(double(zref) / zmax);
  std::vector<double> err;
  for (int z = 1; z < zmax; ++z) {
    const double x = truth.inverse(double(z) / zmax);
    if (x < 0.01 || x > 0.95) continue;
    err.push_back(std::abs(r.exposure(z) / r.exposure(zref) / (x / x_ref) - 1));
  }
  std::sort(err.begin(), err.end());
  return err;
}

MergedImage merge_brackets(const std::vector<std::vector<uint16_t>>& brackets, const std::vector<double>& times,
                           const std::array<RecoveredResponse, 3>& responses, int width, int height) {
  const size_t np = size_t(width) * height * 3;
  if (brackets.size() != times.size() || brackets.empty()) throw Error("merge", "one bracket image per exposure");
  for (const auto& b : brackets)
    if (b.size() != np) throw Error("merge", "bracket images differ in size");
  MergedImage m;
  m.width = width;
  m.height = height;
  m.rgb.assign(np, 0.0f);
  std::vector<double> log_t(times.size());
  for (size_t j = 0; j < times.size(); ++j) log_t[j] = std::log(times[j]);
  std::vector<size_t> saturated;
  float largest = 0;
  for (size_t i = 0; i < np; ++i) {
    const RecoveredResponse& r = responses[i % 3];
    const int zmax = (1 << r.bits) - 1;
    double num = 0, den = 0;
    bool all_saturated = true;
    for (size_t j = 0; j < brackets.size(); ++j) {
      const int z = brackets[j][i];
      if (z < zmax) all_saturated = false;
      // The end codes carry no information about the exposure (clipped): weight 0.
      const double w = (z == 0 || z == zmax) ? 0.0 : hat(z, zmax);
      num += w * (r.g[size_t(z)] - log_t[j]);
      den += w;
    }
    if (den > 0) {
      m.rgb[i] = float(std::exp(num / den));
      largest = std::max(largest, m.rgb[i]);
    } else if (all_saturated) {
      saturated.push_back(i);
    }  // else: black in every exposure, 0
  }
  m.saturated_mask.assign(size_t(width) * height, 0);
  for (size_t i : saturated) {
    m.rgb[i] = largest;
    m.saturated_mask[i / 3] = 1;
  }
  m.saturated = saturated.size();
  return m;
}

Vec3 chart_gains(const std::vector<Vec3>& measured, const std::vector<Vec3>& expected) {
  if (measured.size() != expected.size() || measured.empty()) throw Error("white balance", "one measurement per patch");
  Vec3 g;
  for (int c = 0; c < 3; ++c) {
    double ml = 0, ll = 0;
    for (size_t p = 0; p < measured.size(); ++p) {
      ml += measured[p][c] * expected[p][c];
      ll += expected[p][c] * expected[p][c];
    }
    if (!(ll > 0)) throw Error("white balance", "the chart's expected radiance is zero");
    g[c] = ml / ll;
  }
  return g;
}

namespace {
using nlohmann::json;
namespace fs = std::filesystem;

Vec3 vec3(const json& j) { return {j.at(0).get<double>(), j.at(1).get<double>(), j.at(2).get<double>()}; }

std::vector<std::vector<uint16_t>> read_brackets(const CaptureFiles& files, const json& names, int& w, int& h) {
  std::vector<std::vector<uint16_t>> b;
  for (const json& n : names) {
    int bw, bh;
    b.push_back(files.png_codes(n.get<std::string>(), bw, bh));
    if (b.size() > 1 && (bw != w || bh != h))
      throw Error(files.path(n.get<std::string>()), "bracket size differs from the other exposures");
    w = bw;
    h = bh;
  }
  return b;
}
}  // namespace

namespace {
// The merged HDR images of a capture (hdr/, calibration/hdr/): which an earlier run finished
// (sensor_calibration.json's "files", checked before they are kept: a damaged one is merged
// again), and the writing of new ones with their records.
class HdrImages {
 public:
  explicit HdrImages(const fs::path& dir) : dir_(dir) {
    const fs::path report_path = dir / "calibration" / "sensor_calibration.json";
    if (fs::exists(report_path)) {
      const json old = json::parse(read_file(report_path.string()), nullptr, false);
      if (old.is_object() && old.contains("files")) ledger_ = FileLedger::from_json(old["files"], report_path.string());
    }
  }
  bool finished(const std::string& name) {
    const std::string problem = ledger_.problem(dir_, {name});
    if (!problem.empty() && fs::exists(dir_ / name) && merged_again_++ == 0) first_again_ = problem;
    return problem.empty();
  }
  // A merged image: radiance and the mask of pixels saturated in every exposure.
  void write(const std::string& name, const MergedImage& m, int bw, int bh) {
    std::vector<float> px(size_t(bw) * bh * 4);
    for (size_t p = 0; p < size_t(bw) * bh; ++p) {
      for (int q = 0; q < 3; ++q) px[4 * p + q] = m.rgb[3 * p + q];
      px[4 * p + 3] = m.saturated_mask[p];
    }
    ledger_.add(name, write_exr((dir_ / name).string(), bw, bh, {"R", "G", "B", "saturated"}, px));
  }
  // One line, not one per image: a capture merged by an older cider has no records at all.
  void report_merged_again() const {
    if (merged_again_)
      std::fprintf(stderr, "calibrate: merging again %zu HDR image(s) that did not match their record (first: %s)\n",
                   merged_again_, first_again_.c_str());
  }
  json files() const { return ledger_.to_json(); }

 private:
  fs::path dir_;
  FileLedger ledger_;
  size_t merged_again_ = 0;  // images on disk that did not match their record
  std::string first_again_;
};

// 1. Camera c's response, from its chart brackets and the object captures of its first view.
template <class Rendered>
RecoveredResponse camera_response(const CaptureFiles& files, const json& captures, const std::vector<std::vector<uint16_t>>& chart_br,
                                  int c, const LdrSensor& truth, Rendered&& rendered, const std::string& mpath) {
  std::vector<std::vector<uint16_t>> samples(truth.exposures.size());
  auto take = [&](const std::vector<std::vector<uint16_t>>& br, size_t stride) {
    for (size_t i = 0; i < br[0].size(); i += stride) {
      bool any = false;
      for (const auto& e : br) any = any || e[i] > 0;
      if (!any) continue;  // black in every exposure: no information
      for (size_t j = 0; j < br.size(); ++j) samples[j].push_back(br[j][i]);
    }
  };
  take(chart_br, 7);
  int object_images = 0;
  for (const json& cap : captures) {
    if (cap.at("camera").get<int>() != c || cap.at("turntable").get<int>() != 0) continue;
    if (!rendered(cap)) continue;
    if (object_images++ % 4 != 0) continue;  // every fourth lamp of the view
    int ow = 0, oh = 0;
    take(read_brackets(files, cap.at("brackets"), ow, oh), 13);
  }
  if (samples[0].size() < 200)
    throw Error(mpath, "camera " + std::to_string(c) + ": too few exposed pixels (" + std::to_string(samples[0].size()) +
                           ") to recover its response");
  return recover_response(samples, truth.exposures, truth.bits);
}

// 2. Camera c's colour gains: the chart's patches in the merged chart image cm (w x h)
//    against their expected radiance.
Vec3 camera_gains(const json& chart, const json& views, const MergedImage& cm, int w, int h, int c, const std::string& mpath) {
  const PinholeCamera cam = camera_from_view(views.at(size_t(chart.at("view").get<int>())), mpath);
  const Vec3 lamp = vec3(chart.at("lamp_position_world_m"));
  const double I = chart.at("lamp_intensity_W_per_sr").get<double>();
  std::vector<Vec3> measured, expected;
  for (const json& p : chart.at("patches")) {
    const Vec3 centre = vec3(p.at("center_world_m")), n = vec3(p.at("normal_world")), rho = vec3(p.at("reflectance"));
    const auto px = cam.project(centre);
    if (!px) continue;
    const int cx = int(std::lround(px->x)), cy = int(std::lround(px->y));
    Vec3 sum(0.0);
    int count = 0;
    for (int dy = -3; dy <= 3; ++dy)
      for (int dx = -3; dx <= 3; ++dx) {
        const int x = cx + dx, y = cy + dy;
        if (x < 0 || y < 0 || x >= w || y >= h) continue;
        for (int q = 0; q < 3; ++q) sum[q] += cm.rgb[3 * (size_t(y) * w + x) + q];
        ++count;
      }
    if (count == 0) continue;
    const Vec3 d = lamp - centre;
    const double dist2 = glm::dot(d, d), cos_l = std::max(0.0, glm::dot(n, d) / std::sqrt(dist2));
    measured.push_back(sum / double(count));
    expected.push_back(rho * (I * cos_l / dist2 / std::numbers::pi));
  }
  if (measured.size() < 6) throw Error(mpath, "camera " + std::to_string(c) + ": the colour chart is not in view");
  return chart_gains(measured, expected);
}
// 3. Every capture of camera c: merged, divided by its gains, into hdr/ (and 4. its
//    calibration-session images into calibration/hdr/). Returns the merge's median relative
//    error against the true radiance (NaN when no image was merged now).
template <class Rendered>
double merge_camera(const CaptureFiles& files, const json& manifest, int c, const std::array<RecoveredResponse, 3>& rs,
                    const LdrSensor& truth, Rendered&& rendered, Progress& line, HdrImages& hdr, SensorCalibration& out,
                    SensorCalibration::Camera& cc) {
  const std::vector<double>& times = truth.exposures;
  const json& captures = manifest.at("captures");
  auto merge_to_radiance = [&](const json& brackets, int& bw, int& bh) {
    const auto br = read_brackets(files, brackets, bw, bh);
    MergedImage m = merge_brackets(br, times, rs, bw, bh);
    for (size_t i = 0; i < m.rgb.size(); ++i) m.rgb[i] = float(m.rgb[i] / cc.gains[int(i % 3)]);
    return m;
  };
  std::vector<double> rel;
  for (const json& cap : captures) {
    if (cap.at("camera").get<int>() != c || !rendered(cap)) continue;
    const std::string image = cap.at("image").get<std::string>();
    const std::string target = hdr_image_name(image);
    if (hdr.finished(target)) {
      ++out.kept;
      continue;
    }
    int bw = 0, bh = 0;
    MergedImage m = merge_to_radiance(cap.at("brackets"), bw, bh);
    cc.saturated += m.saturated;
    // The error against the true radiance, on pixels well inside the bracket.
    if (rel.size() < 200000) {
      const ExrImage t = files.exr(image);
      const Vec3 tg = truth.gains(c);
      for (size_t i = 0; i < m.rgb.size(); i += 5) {
        const double L = t.pixels[i];
        const double x = L * tg[int(i % 3)] / truth.white_radiance;
        if (x * times.back() < 0.05 || x * times.front() > 0.9) continue;
        rel.push_back(std::abs(m.rgb[i] / L - 1));
      }
    }
    hdr.write(target, m, bw, bh);
    ++out.merged;
    line.update(double(out.merged + out.kept));
  }
  // 4. This camera's calibration-session images, for the pose calibration (LDR captures
  //    record the checker cube as brackets too).
  if (manifest.contains("calibration"))
    for (const json& im : manifest["calibration"].at("images")) {
      if (im.at("camera").get<int>() != c || !im.contains("brackets")) continue;
      const std::string target = calibration_hdr_name(im.at("image").get<std::string>());
      if (hdr.finished(target)) {
        ++out.kept;
        continue;
      }
      int bw = 0, bh = 0;
      const MergedImage m = merge_to_radiance(im.at("brackets"), bw, bh);  // sets bw, bh
      hdr.write(target, m, bw, bh);
      ++out.merged;
    }
  if (rel.empty()) return std::nan("");
  std::nth_element(rel.begin(), rel.begin() + long(rel.size() / 2), rel.end());
  return rel[rel.size() / 2];
}
}  // namespace

SensorCalibration calibrate_sensor(const std::string& capture_dir, bool progress) {
  const auto t0 = std::chrono::steady_clock::now();
  const fs::path dir(capture_dir);
  const json manifest = load_manifest(capture_dir);
  const std::string mpath = (dir / "manifest.json").string();
  const FolderLock lock(capture_dir, false, "cider calibrate");  // it writes hdr/ into the capture
  if (!manifest.contains("ldr")) throw Error(mpath, "the capture has no LDR brackets (rig key \"ldr\" off)");
  if (!manifest.contains("chart")) throw Error(mpath, "the capture has no colour-chart session");
  const LdrSensor truth = LdrSensor::from_json(manifest["ldr"], mpath);  // for the error report only
  const std::vector<double>& times = truth.exposures;
  size_t hdr_total = manifest.at("captures").size();
  if (manifest.contains("calibration"))
    for (const json& im : manifest["calibration"].at("images")) hdr_total += im.contains("brackets");
  Progress line("calibrate", "HDR image", hdr_total, progress);
  fs::create_directories(dir / "hdr");
  if (manifest.contains("calibration")) fs::create_directories(dir / "calibration" / "hdr");
  HdrImages hdr(dir);
  const CaptureFiles files(capture_dir, manifest);
  SensorCalibration out;
  const json& views = manifest.at("views");
  const json& captures = manifest.at("captures");
  // A capture rendered only in part (render --views) has brackets for the views it holds;
  // the linear image, written after its brackets, marks a capture done. In a complete
  // capture a missing bracket stays an error naming it. (Resampling refuses partial captures.)
  const bool partial = manifest.value("status", "") != "complete";
  auto rendered = [&](const json& cap) { return !partial || fs::exists(dir / cap.at("image").get<std::string>()); };
  json cams_json = json::array();
  for (const json& chart : manifest["chart"].at("images")) {
    const int c = chart.at("camera").get<int>();
    SensorCalibration::Camera cc;
    cc.camera = c;
    int w = 0, h = 0;
    const auto chart_br = read_brackets(files, chart.at("brackets"), w, h);
    const RecoveredResponse r = camera_response(files, captures, chart_br, c, truth, rendered, mpath);
    const std::array<RecoveredResponse, 3> rs{r, r, r};
    {  // The recovered shape against the true curve.
      const std::vector<double> err = response_shape_errors(r, truth.response);
      cc.response_median_error = err.empty() ? 0 : err[err.size() / 2];
      cc.response_worst_error = err.empty() ? 0 : err.back();
    }
    cc.gains = camera_gains(chart, views, merge_brackets(chart_br, times, rs, w, h), w, h, c, mpath);
    const Vec3 g = truth.gains(c);
    cc.gain_ratio_error = std::max(std::abs((cc.gains.x / cc.gains.y) / (g.x / g.y) - 1),
                                   std::abs((cc.gains.z / cc.gains.y) / (g.z / g.y) - 1));
    cc.radiance_median_error = merge_camera(files, manifest, c, rs, truth, rendered, line, hdr, out, cc);
    cams_json.push_back({{"camera", c},
                         {"response_shape_error", {{"median", cc.response_median_error}, {"worst", cc.response_worst_error},
                                                   {"range", "codes whose true exposure x is in [0.01, 0.95]"}}},
                         {"gains_merged_units_per_radiance", {cc.gains.x, cc.gains.y, cc.gains.z}},
                         {"gain_ratio_error", cc.gain_ratio_error},
                         {"radiance_median_relative_error", cc.radiance_median_error},
                         {"saturated_pixel_channels", cc.saturated},
                         {"response_g", r.g}});
    out.cameras.push_back(cc);
  }
  line.finish();
  hdr.report_merged_again();
  out.seconds = seconds_since(t0);
  out.path = (dir / "calibration" / "sensor_calibration.json").string();
  fs::create_directories(dir / "calibration");
  const json report = {{"format", "cider-sensor-calibration"}, {"format_version", 1}, {"software", software_json()},
                       {"method", "Debevec-Malik response (channels pooled, 256 knots, lambda 100), hat-weighted merge, "
                                  "colour gains from the chart by least squares through the origin (measure/hdr.h)"},
                       {"cameras", cams_json},
                       {"hdr_images_merged", out.merged},
                       {"hdr_images_kept", out.kept},
                       {"seconds", out.seconds},
                       {"files", hdr.files()}};
  write_file_atomic(out.path, report.dump(2) + "\n");
  return out;
}

}  // namespace cider
