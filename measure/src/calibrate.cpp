#include "cider/calibrate.h"

#include <tbb/parallel_for.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include "cider/capture.h"
#include "cider/error.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/image_io.h"
#include "cider/rig.h"
#include "cider/scene.h"
#include "grid_lines.h"

namespace cider {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {
using namespace grid_lines;

// One face's board: its lattice of square corners in world coordinates — the inner corners
// the detector finds and the outer ring where the squares meet the face's white margin —
// row-major, (cols + 1) x (rows + 1), and the square colour pattern.
struct Board {
  int surface = 0, cols = 0, rows = 0;
  double margin_u = 0, margin_v = 0;  // the white margin's width, in squares along u and v
  std::vector<Vec3> corners;  // lattice (i, j), i = 0..cols, j = 0..rows, at corners[j * (cols + 1) + i]
  bool half_turn_symmetric = false;
};

// Position on a mesh at texture coordinate uv (the triangle that contains it).
bool point_at_uv(const Mesh& m, const Vec2& uv, Vec3& out) {
  for (size_t t = 0; t < m.triangle_count(); ++t) {
    glm::dvec2 a(m.uvs[m.indices[3 * t]]), b(m.uvs[m.indices[3 * t + 1]]), c(m.uvs[m.indices[3 * t + 2]]);
    double det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
    if (std::abs(det) < 1e-18) continue;
    double l1 = ((uv.x - a.x) * (c.y - a.y) - (c.x - a.x) * (uv.y - a.y)) / det;
    double l2 = ((b.x - a.x) * (uv.y - a.y) - (uv.x - a.x) * (b.y - a.y)) / det;
    if (l1 < -1e-9 || l2 < -1e-9 || l1 + l2 > 1 + 1e-9) continue;
    glm::dvec3 pa(m.positions[m.indices[3 * t]]), pb(m.positions[m.indices[3 * t + 1]]), pc(m.positions[m.indices[3 * t + 2]]);
    out = (1 - l1 - l2) * pa + l1 * pb + l2 * pc;
    return true;
  }
  return false;
}

std::vector<Board> boards_of(const Scene& cube, const std::string& src) {
  std::vector<Board> out;
  for (size_t s = 0; s < cube.meshes().size(); ++s) {
    const Mesh& m = cube.meshes()[s];
    const MaterialField& f = cube.materials()[m.material];
    if (f.type != FieldType::Checker || m.uvs.empty()) continue;
    Board b;
    b.surface = int(s);
    b.cols = f.cols;
    b.rows = f.rows;
    b.half_turn_symmetric = (f.cols + f.rows) % 2 == 0;  // a half turn maps square (0,0) to one of its colour
    double span = 1 - 2 * f.margin;
    b.margin_u = f.margin * f.cols / span;
    b.margin_v = f.margin * f.rows / span;
    for (int j = 0; j <= f.rows; ++j)
      for (int i = 0; i <= f.cols; ++i) {
        Vec3 p;
        if (!point_at_uv(m, {f.margin + span * i / f.cols, f.margin + span * j / f.rows}, p))
          throw Error(src, "calibration face " + m.name + ": a board corner lies outside its UV layout");
        b.corners.push_back(p);
      }
    out.push_back(std::move(b));
  }
  if (out.empty()) throw Error(src, "the calibration scene has no checker boards");
  return out;
}

// Luminance as doubles (unquantised: what the grid-line fit reads). `path` names the image
// in errors: no R, G, B channels, or a NaN / Inf pixel.
cv::Mat to_gray(const ExrImage& img, const std::string& path) {
  const int nc = int(img.channels.size()), R = img.channel("R"), G = img.channel("G"), B = img.channel("B");
  if (R < 0 || G < 0 || B < 0) throw Error(path, "has no R, G and B channels");
  cv::Mat g(img.height, img.width, CV_64FC1);
  for (int r = 0; r < img.height; ++r)
    for (int c = 0; c < img.width; ++c) {
      const size_t p = size_t(r) * img.width + c;
      const double v =
          0.2126 * img.pixels[p * nc + R] + 0.7152 * img.pixels[p * nc + G] + 0.0722 * img.pixels[p * nc + B];
      if (!std::isfinite(v)) throw Error(path, "NaN or Inf at pixel (" + std::to_string(c) + ", " + std::to_string(r) + ")");
      g.at<double>(r, c) = v;
    }
  return g;
}

// The luminance tone-mapped to 8 bits (the detector needs them): the 99.5th percentile at 230.
cv::Mat to_gray8(const cv::Mat& gray) {
  std::vector<double> sorted(gray.begin<double>(), gray.end<double>());
  const size_t q = sorted.size() * 995 / 1000;
  std::nth_element(sorted.begin(), sorted.begin() + q, sorted.end());
  const double scale = sorted[q] > 0 ? 230.0 / sorted[q] : 1.0;
  cv::Mat g8(gray.rows, gray.cols, CV_8UC1);
  for (int r = 0; r < gray.rows; ++r)
    for (int c = 0; c < gray.cols; ++c)
      g8.at<uint8_t>(r, c) = uint8_t(std::clamp(gray.at<double>(r, c) * scale, 0.0, 255.0) + 0.5);
  return g8;
}

// Mean grey level (3 x 3 pixels) at continuous corner-grid coordinates (a, b); -1 outside
// the image.
double level_at(const cv::Mat& g, const std::vector<cv::Point2f>& c, int w, int h, double a, double b) {
  cv::Point2f p = grid_point(c, w, h, a, b);
  int x = int(std::lround(p.x)), y = int(std::lround(p.y));
  if (x < 1 || y < 1 || x + 1 >= g.cols || y + 1 >= g.rows) return -1;
  double s = 0;
  for (int dy = -1; dy <= 1; ++dy)
    for (int dx = -1; dx <= 1; ++dx) s += g.at<uint8_t>(y + dy, x + dx);
  return s / 9;
}

// Board square (i, j), 0..cols-1 along u: its boundaries are the inner corners, so its
// centre is at corner coordinates (i - 0.5, j - 0.5).
double square_level(const cv::Mat& g, const std::vector<cv::Point2f>& c, int w, int h, int i, int j) {
  return level_at(g, c, w, h, i - 0.5, j - 0.5);
}

// A detection is the whole board only if the band just outside it (a third of a square
// beyond the outer edge, inside the face's white margin) is white all round; a smaller
// board's pattern found inside a larger face has checker squares there.
bool is_whole_board(const cv::Mat& g, const std::vector<cv::Point2f>& c, int cols, int rows) {
  const int w = cols - 1, h = rows - 1;
  double a = square_level(g, c, w, h, 1, 1), b = square_level(g, c, w, h, 2, 1);
  if (a < 0 || b < 0) return false;
  double threshold = 0.5 * (a + b);
  const double out_lo = -1.0 - 1.0 / 3, out_hi_u = w + 1.0 / 3, out_hi_v = h + 1.0 / 3;
  auto light = [&](double x, double y) {
    double v = level_at(g, c, w, h, x, y);
    return v < 0 || v >= threshold;  // outside the image: no evidence either way
  };
  for (int i = 0; i < cols; ++i)
    if (!light(i - 0.5, out_lo) || !light(i - 0.5, out_hi_v)) return false;
  for (int j = 0; j < rows; ++j)
    if (!light(out_lo, j - 0.5) || !light(out_hi_u, j - 0.5)) return false;
  return true;
}

// Puts the detected corners into the board's order (i along u, j along v): the image must
// show the board front side (cross(d_u, d_v) < 0 in image coordinates, y down) and square
// (1, 1) — black when 1 + 1 is even, as square (0, 0) — darker than square (2, 1).
// Returns false when the orientation is ambiguous (half-turn symmetric boards), leaving
// `c` in a front-side order for the caller to resolve with a pose.
bool orient(std::vector<cv::Point2f>& c, const cv::Mat& g, int cols, int rows, bool symmetric) {
  const int w = cols - 1, h = rows - 1;
  auto flip_u = [&] {
    for (int j = 0; j < h; ++j) std::reverse(c.begin() + j * w, c.begin() + (j + 1) * w);
  };
  cv::Point2f du = c[1] - c[0], dv = c[w] - c[0];
  if (du.x * dv.y - du.y * dv.x > 0) flip_u();  // mirrored order: make it the front side
  if (symmetric) return false;
  double dark = square_level(g, c, w, h, 1, 1), light = square_level(g, c, w, h, 2, 1);
  if (dark > light) std::reverse(c.begin(), c.end());  // a half turn
  return true;
}

// The smallest distance between neighbouring corners of a detected board (pixels).
double min_corner_spacing(const std::vector<cv::Point2f>& c, int nc, int nr) {
  double m = 1e300;
  for (int j = 0; j < nr; ++j)
    for (int i = 0; i < nc; ++i) {
      if (i + 1 < nc) m = std::min(m, double(cv::norm(c[size_t(j) * nc + i + 1] - c[size_t(j) * nc + i])));
      if (j + 1 < nr) m = std::min(m, double(cv::norm(c[size_t(j + 1) * nc + i] - c[size_t(j) * nc + i])));
    }
  return m;
}

// Boards whose squares are this small in some direction (strongly foreshortened: the top
// face from 20 deg, ~3.4 px) are the least accurate, so they are used only when a camera has
// too few corners without them: including them moves camera 1's corners from 0.0052 to 0.0070 px and its rotation from 0.0012 to 0.0021 deg (camera 4:
// 0.0011 -> 0.0004 deg), docs/calibration.md.
constexpr double kMinSquarePx = 6.0;

// One board in one image: its corners found, each with its index in the board's lattice
// (Board::corners).
struct Observation {
  int board;
  double angle;
  std::vector<cv::Point2f> image;
  std::vector<int> lattice_index;
  bool ambiguous;
  bool foreshortened = false;
};

}  // namespace

namespace {

// Every board the camera's calibration images show, with its corners refined (times into cc).
std::vector<Observation> detect_boards(const json& cal, int cam, const CaptureFiles& files, const Intrinsics& K,
                                       const std::vector<Board>& boards, CameraCalibration& cc) {
  std::vector<Observation> obs;
  for (const json& im : cal.at("images")) {
    if (im.at("camera").get<int>() != cam) continue;
    // An LDR camera recorded brackets: the poses come from their merge (calibration/hdr/,
    // written by the sensor calibration), not from the true radiance in `image`.
    const bool ldr = im.contains("brackets");
    const std::string relative =
        ldr ? calibration_hdr_name(im.at("image").get<std::string>()) : im.at("image").get<std::string>();
    const std::string path = files.path(relative);
    if (ldr && !fs::exists(path))
      throw Error(path, "missing: this LDR capture's calibration images must be merged first (the sensor "
                        "calibration; cider calibrate runs it)");
    ExrImage img = files.exr(relative);
    if (img.width != K.width || img.height != K.height) throw Error(path, "size does not match the rig's intrinsics");
    const cv::Mat gray = to_gray(img, path), g = to_gray8(gray);
    double angle = im.at("turntable_angle_deg").get<double>() * std::numbers::pi / 180;
    bool any = false;
    for (size_t b = 0; b < boards.size(); ++b) {
      std::vector<cv::Point2f> corners;
      const auto t_detect = std::chrono::steady_clock::now();
      // Without CALIB_CB_ACCURACY (its upsampled sub-pixel pass): the grid lines replace the
      // detector's positions, and it took half the time (11 -> 5 s on the default rig) for the
      // same accuracy. CALIB_CB_EXHAUSTIVE finds the foreshortened boards.
      const bool found = cv::findChessboardCornersSB(g, cv::Size(boards[b].cols - 1, boards[b].rows - 1), corners,
                                                     cv::CALIB_CB_EXHAUSTIVE);
      cc.seconds_detect += seconds_since(t_detect);
      if (!found) continue;
      if (!is_whole_board(g, corners, boards[b].cols, boards[b].rows)) continue;
      const int nc = boards[b].cols - 1, nr = boards[b].rows - 1;
      const bool foreshortened = min_corner_spacing(corners, nc, nr) < kMinSquarePx;
      const bool known = orient(corners, g, boards[b].cols, boards[b].rows, boards[b].half_turn_symmetric);
      const auto t_refine = std::chrono::steady_clock::now();
      std::vector<cv::Point2f> lattice = extend_lattice(corners, nc, nr);
      const std::vector<CornerSource> source =
          refine_by_grid_lines(gray, lattice, nc + 2, nr + 2, boards[b].margin_u, boards[b].margin_v);
      cc.seconds_refine += seconds_since(t_refine);
      Observation o{int(b), angle, {}, {}, !known, foreshortened};
      for (size_t k = 0; k < lattice.size(); ++k)
        if (source[k] != CornerSource::guess) {
          o.image.push_back(lattice[k]);
          o.lattice_index.push_back(int(k));
        }
      obs.push_back(std::move(o));
      any = true;
    }
    cc.images_used += any;
  }
  return obs;
}

// A camera's pose (OpenCV, lab to camera) and the corners it was fitted to.
struct PoseFit {
  cv::Vec3d rvec, tvec;
  std::vector<cv::Point3d> X;  // the corners used, lab frame
  std::vector<cv::Point2d> x;  // and their image positions
};

// The camera's pose from its boards: PnP from each orientable board alone, the pose most
// others agree with, then every agreeing board refined jointly. false when fewer than
// min_points corners agree (cc.problem says why).
bool fit_pose(std::vector<Observation>& obs, const std::vector<Board>& boards, const cv::Matx33d& Kcv, int min_points,
              int cam, CameraCalibration& cc, PoseFit& fit) {
  cv::Vec3d& rvec = fit.rvec;
  cv::Vec3d& tvec = fit.tvec;
  std::vector<cv::Point3d>& X = fit.X;
  std::vector<cv::Point2d>& x = fit.x;
  const auto t_pose = std::chrono::steady_clock::now();
  {
    size_t sharp_points = 0;
    for (const Observation& o : obs)
      if (!o.foreshortened) sharp_points += o.image.size();
    if (int(sharp_points) >= min_points)
      std::erase_if(obs, [](const Observation& o) { return o.foreshortened; });
  }
  // The lattice seen after a half turn: index k becomes n - 1 - k (row-major order reversed).
  auto half_turn = [&](const Observation& o, int k) { return int(boards[o.board].corners.size()) - 1 - k; };
  auto object_points = [&](const Observation& o, bool reversed = false) {
    std::vector<cv::Point3d> pts;
    for (int k : o.lattice_index) {
      const Vec3 q = turntable_rotation(o.angle) * boards[o.board].corners[size_t(reversed ? half_turn(o, k) : k)];
      pts.push_back({q.x, q.y, q.z});
    }
    return pts;
  };
  auto board_rms = [&](const Observation& o, const cv::Vec3d& r, const cv::Vec3d& t, bool reversed) {
    std::vector<cv::Point2d> proj;
    cv::projectPoints(object_points(o, reversed), r, t, Kcv, cv::noArray(), proj);
    double se = 0;
    for (size_t k = 0; k < proj.size(); ++k) se += std::pow(cv::norm(cv::Point2d(o.image[k]) - proj[k]), 2);
    return std::sqrt(se / double(proj.size()));
  };
  // A board that agrees with a pose reprojects within this (clean corners: 0.01-0.05 px).
  constexpr double kInlierPx = 1.0;
  // 1. A robust initial pose: PnP from each orientable board alone, keeping the pose most
  //    other orientable boards agree with (a board matched or oriented wrongly would
  //    otherwise pull the joint fit tens of degrees off, silently).
  int best_inliers = -1;
  double best_rms = 1e300;
  for (const Observation& o : obs) {
    if (o.ambiguous) continue;
    cv::Vec3d r, t;
    std::vector<cv::Point2d> img(o.image.begin(), o.image.end());
    if (!cv::solvePnP(object_points(o), img, Kcv, cv::noArray(), r, t, false, cv::SOLVEPNP_IPPE)) continue;
    int inliers = 0;
    double rms_sum = 0;
    for (const Observation& q : obs)
      if (!q.ambiguous) {
        const double e = board_rms(q, r, t, false);
        if (e < kInlierPx) {
          ++inliers;
          rms_sum += e;
        }
      }
    if (inliers > best_inliers || (inliers == best_inliers && rms_sum < best_rms)) {
      best_inliers = inliers;
      best_rms = rms_sum;
      rvec = r;
      tvec = t;
    }
  }
  // 2. Every board that agrees with it (half-turn-symmetric ones in the order that does),
  //    jointly refined; then once more without any board the refinement left outside.
  int rejected = 0;
  for (int pass = 0; pass < 2; ++pass) {
    X.clear();
    x.clear();
    rejected = 0;
    int accepted = 0;
    for (Observation& o : obs) {
      const double fwd = board_rms(o, rvec, tvec, false);
      const double rev = o.ambiguous ? board_rms(o, rvec, tvec, true) : 1e300;
      if (std::min(fwd, rev) >= kInlierPx) {
        ++rejected;
        continue;
      }
      if (rev < fwd)
        for (int& k : o.lattice_index) k = half_turn(o, k);
      o.ambiguous = false;
      auto P = object_points(o);
      X.insert(X.end(), P.begin(), P.end());
      for (auto& p : o.image) x.push_back(p);
      ++accepted;
    }
    cc.boards = accepted;
    if (int(X.size()) < min_points) break;
    cv::solvePnPRefineLM(X, x, Kcv, cv::noArray(), rvec, tvec,
                         cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 200, 1e-12));
  }
  cc.seconds_pose = seconds_since(t_pose);
  if (int(X.size()) < min_points) {
    cc.problem = "camera " + std::to_string(cam) + ": only " + std::to_string(X.size()) +
                 " corners of boards that agree on one pose (need " + std::to_string(min_points) + "; " +
                 std::to_string(rejected) + " boards disagreed): the target is not seen well enough";
    return false;
  }
  cc.boards_rejected = rejected;
  return true;
}

// The pose's errors against the true camera, and the pose itself, into cc.
void score_pose(const PoseFit& fit, const PinholeCamera& truth, const cv::Matx33d& Kcv, CameraCalibration& cc) {
  const std::vector<cv::Point3d>& X = fit.X;
  const std::vector<cv::Point2d>& x = fit.x;
  {  // The corners against the true projections (the reprojection RMS understates them).
    double se_true = 0;
    for (size_t k = 0; k < X.size(); ++k) {
      auto p = truth.project(Vec3(X[k].x, X[k].y, X[k].z));
      if (p) se_true += std::pow(p->x - x[k].x, 2) + std::pow(p->y - x[k].y, 2);
    }
    cc.corner_error_true_px = std::sqrt(se_true / double(X.size()));
  }
  std::vector<cv::Point2d> proj;
  cv::projectPoints(X, fit.rvec, fit.tvec, Kcv, cv::noArray(), proj);
  double se = 0;
  for (size_t k = 0; k < proj.size(); ++k) se += std::pow(cv::norm(x[k] - proj[k]), 2);
  cc.reprojection_rms_px = std::sqrt(se / proj.size());
  cc.points = int(X.size());
  cv::Matx33d R;
  cv::Rodrigues(fit.rvec, R);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) cc.R_lab[c][r] = R(r, c);
    cc.t_lab[r] = fit.tvec[r];
  }
  glm::dmat3 dR = cc.R_lab * glm::transpose(truth.R);
  double tr = (dR[0][0] + dR[1][1] + dR[2][2] - 1) / 2;
  cc.rotation_error_deg = std::acos(std::clamp(tr, -1.0, 1.0)) * 180 / std::numbers::pi;
  cc.translation_error_mm = glm::length(cc.t_lab - truth.t) * 1e3;
  cc.center_error_mm = glm::length(-glm::transpose(cc.R_lab) * cc.t_lab - truth.center()) * 1e3;
  cc.ok = true;
}

// cameras_estimated.json: the estimates, with per-view world poses for the resampler.
void write_estimates(CalibrationReport& report, const json& m) {
  json cams = json::array(), views = json::array();
  for (const CameraCalibration& c : report.cameras) {
    json R = json::array();
    for (int r = 0; r < 3; ++r) R.push_back({c.R_lab[0][r], c.R_lab[1][r], c.R_lab[2][r]});
    cams.push_back({{"camera", c.camera}, {"ok", c.ok}, {"problem", c.problem}, {"R_lab_to_camera", R},
                    {"t_lab_to_camera", {c.t_lab.x, c.t_lab.y, c.t_lab.z}}, {"images_used", c.images_used},
                    {"boards", c.boards}, {"boards_rejected", c.boards_rejected}, {"points", c.points},
                    {"reprojection_rms_px", c.reprojection_rms_px}, {"corner_error_true_px", c.corner_error_true_px},
                    {"rotation_error_deg", c.rotation_error_deg}, {"translation_error_mm", c.translation_error_mm},
                    {"center_error_mm", c.center_error_mm}});
  }
  for (const json& v : m.at("views")) {
    const CameraCalibration& c = report.cameras.at(v.at("camera").get<int>());
    if (!c.ok) continue;
    double a = v.at("turntable_angle_deg").get<double>() * std::numbers::pi / 180;
    // x_cam = R_lab x_lab + t, x_lab = R_y(a) x_world  =>  R_world = R_lab R_y(a).
    const glm::dmat3 Rw = c.R_lab * turntable_rotation(a);
    json R = json::array();
    for (int r = 0; r < 3; ++r) R.push_back({Rw[0][r], Rw[1][r], Rw[2][r]});
    json ve = v;
    ve["R_world_to_camera"] = R;
    ve["t_world_to_camera"] = {c.t_lab.x, c.t_lab.y, c.t_lab.z};
    Vec3 centre = -glm::transpose(Rw) * c.t_lab;
    ve["camera_center_world_m"] = {centre.x, centre.y, centre.z};
    views.push_back(ve);
  }
  for (const CameraCalibration& c : report.cameras) {
    report.seconds_detect += c.seconds_detect;
    report.seconds_refine += c.seconds_refine;
    report.seconds_pose += c.seconds_pose;
  }
  json outj = {{"format", "cider-cameras"}, {"format_version", 1}, {"software", software_json()},
               {"method", "findChessboardCornersSB (exhaustive) per face board; corners refined as intersections of grid "
                          "lines fitted to area-rule edge points (flat-fielded; outer ring against the margin "
                          "included); solvePnP on orientable boards; half-turn-symmetric boards oriented by that pose; "
                          "solvePnPRefineLM over all turntable angles"},
               {"conventions", "OpenCV poses; lab frame = turntable frame at angle 0"},
               {"cameras", cams}, {"views", views}, {"seconds", report.seconds},
               {"thread_seconds", {{"detector", report.seconds_detect}, {"grid_lines", report.seconds_refine},
                                   {"poses", report.seconds_pose}}}};
  write_file_atomic(report.path, outj.dump(2) + "\n");
}

}  // namespace

CalibrationReport calibrate_capture(const std::string& capture_dir, int min_points) {
  auto t0 = std::chrono::steady_clock::now();
  json m = load_manifest(capture_dir);
  // It writes into the capture: no render, and no other calibration, at the same time.
  const FolderLock lock(capture_dir, false, "cider calibrate");
  std::string mpath = (fs::path(capture_dir) / "manifest.json").string();
  if (!m.contains("calibration")) throw Error(mpath, "has no calibration session (render it with a rig that has calibration_target)");
  const json& cal = m["calibration"];
  auto cube = Scene::load_gltf((fs::path(capture_dir) / cal.at("scene").get<std::string>()).string());
  std::vector<Board> boards = boards_of(*cube, cube->source());
  Rig rig = Rig::from_json(m.at("rig"), mpath);
  const Intrinsics& K = rig.intrinsics;
  cv::Matx33d Kcv(K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1);
  const int n_cams = int(rig.camera_elevations.size());
  const CaptureFiles files(capture_dir, m);

  CalibrationReport report;
  report.cameras.resize(n_cams);
  tbb::parallel_for(0, n_cams, [&](int cam) {
    CameraCalibration& cc = report.cameras[cam];
    cc.camera = cam;
    std::vector<Observation> obs = detect_boards(cal, cam, files, K, boards, cc);
    PoseFit fit;
    // The truth: the rig's camera with the turntable at 0 (world = lab frame).
    if (fit_pose(obs, boards, Kcv, min_points, cam, cc, fit)) score_pose(fit, rig.camera_at(0.0, cam), Kcv, cc);
  });
  report.seconds = seconds_since(t0);
  report.path = (fs::path(capture_dir) / "calibration" / "cameras_estimated.json").string();
  const bool failed = std::any_of(report.cameras.begin(), report.cameras.end(), [](const auto& c) { return !c.ok; });
  if (failed && fs::exists(report.path)) {
    // Earlier estimates in which every camera was calibrated stay (a damaged file does not).
    const json earlier = json::parse(read_file(report.path), nullptr, false);
    bool good = !earlier.is_discarded() && earlier.is_object() && earlier.contains("cameras") &&
                earlier["cameras"].is_array() && earlier["cameras"].size() == report.cameras.size();
    if (good)
      for (const json& c : earlier["cameras"]) good = good && c.is_object() && c.value("ok", false);
    if (good) {
      report.kept_earlier = true;
      return report;
    }
  }
  write_estimates(report, m);
  return report;
}

std::map<int, PinholeCamera> load_estimated_views(const std::string& capture_dir) {
  std::string path = (fs::path(capture_dir) / "calibration" / "cameras_estimated.json").string();
  std::ifstream f(path);
  if (!f) throw Error(path, "no estimated cameras: run cider calibrate first");
  json j = json::parse(f, nullptr, false);
  if (j.is_discarded()) throw Error(path, "malformed estimated cameras file (not JSON)");
  check_format(j, path, "cider-cameras", 1, 1);
  if (!j.contains("views")) throw Error(path, "malformed estimated cameras file (no views)");
  std::map<int, PinholeCamera> out;
  for (const json& v : j["views"]) out[v.value("view", -1)] = camera_from_view(v, path);
  return out;
}

}  // namespace cider
