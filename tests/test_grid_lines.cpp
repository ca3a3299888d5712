// The calibration's sub-pixel corners (measure/src/grid_lines.h) against exact images: a
// checker board seen through a homography, each pixel the exact area integral of the board
// over its footprint (polygon clipping: under a homography every square is a quadrilateral
// and every edge straight), times a smooth illumination. The true corners are the homography
// of the lattice, so the refined ones are checked against independent truth, including the
// two biases such a refinement can carry: a window a fraction of a step short of [-w, w] (0.1 px on
// foreshortened boards) and the lamp's illumination gradient (0.004-0.03 px).
#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/core.hpp>
#include <random>

#include "grid_lines.h"

using namespace cider::grid_lines;

namespace {

using Poly = std::vector<cv::Point2d>;

// Sutherland-Hodgman: the part of a convex polygon on the side a . x <= b.
Poly clip(const Poly& p, cv::Point2d a, double b) {
  Poly out;
  for (size_t k = 0; k < p.size(); ++k) {
    const cv::Point2d P = p[k], Q = p[(k + 1) % p.size()];
    const double dp = a.dot(P) - b, dq = a.dot(Q) - b;
    if (dp <= 0) out.push_back(P);
    if ((dp < 0) != (dq < 0) && dp != dq) out.push_back(P + (Q - P) * (dp / (dp - dq)));
  }
  return out;
}

double area(const Poly& p) {
  double s = 0;
  for (size_t k = 0; k < p.size(); ++k) s += p[k].cross(p[(k + 1) % p.size()]);
  return 0.5 * std::abs(s);
}

struct SyntheticBoard {
  int cols, rows;
  double margin;      // the white margin, in squares
  cv::Matx33d H;      // board coordinates (square units) -> pixels
  double gx, gy;      // illumination's relative gradient per pixel, about the image centre
  int width = 240, height = 200;

  cv::Point2d project(double i, double j) const {
    cv::Vec3d p = H * cv::Vec3d(i, j, 1);
    return {p[0] / p[2], p[1] / p[2]};
  }
  // Luminance: white 0.8, dark squares 0.04 (the cube's), background 0; square (0, 0) dark.
  cv::Mat render() const {
    cv::Mat img(height, width, CV_64F, cv::Scalar(0));
    auto add_quad = [&](double i0, double j0, double i1, double j1, double albedo) {
      Poly q{project(i0, j0), project(i1, j0), project(i1, j1), project(i0, j1)};
      double x0 = 1e9, y0 = 1e9, x1 = -1e9, y1 = -1e9;
      for (auto& p : q) x0 = std::min(x0, p.x), y0 = std::min(y0, p.y), x1 = std::max(x1, p.x), y1 = std::max(y1, p.y);
      for (int y = std::max(0, int(std::floor(y0))); y <= std::min(height - 1, int(std::ceil(y1))); ++y)
        for (int x = std::max(0, int(std::floor(x0))); x <= std::min(width - 1, int(std::ceil(x1))); ++x) {
          Poly c = clip(clip(clip(clip(q, {1, 0}, x + 0.5), {-1, 0}, -(x - 0.5)), {0, 1}, y + 0.5), {0, -1}, -(y - 0.5));
          if (c.size() >= 3) img.at<double>(y, x) += albedo * area(c);
        }
    };
    add_quad(-margin, -margin, cols + margin, rows + margin, 0.8);  // the face, white
    for (int j = 0; j < rows; ++j)
      for (int i = 0; i < cols; ++i)
        if ((i + j) % 2 == 0) add_quad(i, j, i + 1, j + 1, 0.04 - 0.8);  // dark squares replace white
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x)
        img.at<double>(y, x) *= 1 + gx * (x - 0.5 * width) + gy * (y - 0.5 * height);
    return img;
  }
};

// A board tilted `tilt_deg` about the image x axis (foreshortening the j direction), squares of
// `square_px` pixels where it faces the camera, centred in the image.
SyntheticBoard make_board(int cols, int rows, double margin, double square_px, double tilt_deg, double roll_deg, double gx,
                          double gy) {
  const double f = 850, Z = 0.5, s = square_px * Z / f;  // square size in metres at distance Z
  const double t = tilt_deg * CV_PI / 180, r = roll_deg * CV_PI / 180;
  cv::Matx33d Rx(1, 0, 0, 0, std::cos(t), -std::sin(t), 0, std::sin(t), std::cos(t));
  cv::Matx33d Rz(std::cos(r), -std::sin(r), 0, std::sin(r), std::cos(r), 0, 0, 0, 1);
  cv::Matx33d R = Rz * Rx;
  SyntheticBoard b{cols, rows, margin, {}, gx, gy};
  cv::Matx33d K(f, 0, 0.5 * b.width - 0.5 + 0.137, 0, f, 0.5 * b.height - 0.5 + 0.291, 0, 0, 1);  // off-grid phase
  // Board point (i, j) -> camera: R (s (i - cols/2), s (j - rows/2), 0) + (0, 0, Z).
  cv::Matx33d M(R(0, 0) * s, R(0, 1) * s, 0, R(1, 0) * s, R(1, 1) * s, 0, R(2, 0) * s, R(2, 1) * s, Z);
  cv::Matx33d centre(1, 0, -0.5 * cols, 0, 1, -0.5 * rows, 0, 0, 1);
  b.H = K * M * centre;
  return b;
}

struct Result {
  double inner_rms = 0, outer_rms = 0, worst = 0;
  int inner = 0, outer = 0, outer_dropped = 0;
};

// The detector's inner corners (the truth plus up to 0.2 px of error), extended and refined.
Result refine(const SyntheticBoard& b, uint32_t seed) {
  const cv::Mat img = b.render();
  const int nc = b.cols - 1, nr = b.rows - 1;
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> jitter(-0.2, 0.2);
  std::vector<cv::Point2f> inner;
  for (int j = 1; j < b.rows; ++j)
    for (int i = 1; i < b.cols; ++i) {
      cv::Point2d p = b.project(i, j);
      inner.emplace_back(float(p.x + jitter(rng)), float(p.y + jitter(rng)));
    }
  std::vector<cv::Point2f> lattice = extend_lattice(inner, nc, nr);
  std::vector<CornerSource> source = refine_by_grid_lines(img, lattice, nc + 2, nr + 2, b.margin, b.margin);
  Result r;
  double se_in = 0, se_out = 0;
  for (int j = 0; j <= b.rows; ++j)
    for (int i = 0; i <= b.cols; ++i) {
      const size_t k = size_t(j) * (b.cols + 1) + i;
      const bool outer = i == 0 || j == 0 || i == b.cols || j == b.rows;
      if (source[k] == CornerSource::guess) {
        r.outer_dropped += outer;
        continue;
      }
      const double e = cv::norm(cv::Point2d(lattice[k]) - b.project(i, j));
      r.worst = std::max(r.worst, e);
      (outer ? se_out : se_in) += e * e;
      ++(outer ? r.outer : r.inner);
      EXPECT_TRUE(outer || source[k] == CornerSource::lines) << "inner corner (" << i << ", " << j << ") not refined";
    }
  r.inner_rms = std::sqrt(se_in / std::max(1, r.inner));
  r.outer_rms = std::sqrt(se_out / std::max(1, r.outer));
  return r;
}

}  // namespace

// The area rule is exact for the box-filtered straight edges of an evenly lit board; what
// is left is the bilinear interpolation between pixel centres on oblique lines. Measured
// (seeds 1-3): inner 0.0010-0.0011 px RMS, outer 0.0012 px, worst 0.003 px.
TEST(GridLines, CornersOfAnEvenlyLitBoardAreExact) {
  for (uint32_t seed = 1; seed <= 3; ++seed) {
    SyntheticBoard b = make_board(8, 6, 0.76, 10.0, 20.0, 7.0, 0.0, 0.0);
    Result r = refine(b, seed);
    EXPECT_EQ(r.inner, 7 * 5);
    EXPECT_EQ(r.outer_dropped, 0);
    EXPECT_LT(r.inner_rms, 0.002) << "seed " << seed;
    EXPECT_LT(r.outer_rms, 0.003) << "seed " << seed;
    EXPECT_LT(r.worst, 0.006) << "seed " << seed;
  }
}

// Strongly foreshortened (squares ~6.5 px across the tilt, so the edge window is
// 0.45 x 6.5 = 2.9 px, not a multiple of the 1/8 px step) under a lamp's gradient of 0.4 %
// per pixel, with a narrow margin (half a square, ~3 px, then the face's edge and a black
// background). Measured (seeds 1-3): inner 0.0018-0.0019 px RMS, outer 0.0017-0.0019 px,
// worst 0.006 px; the two outer rows, whose half-square margin leaves no room for the edge
// window, are dropped, not guessed. With either fix undone the same boards show 0.012 px
// (no flat field) and 0.022-0.041 px (the window a fraction of a step short).
TEST(GridLines, ForeshortenedUnevenlyLitBoardStaysUnbiased) {
  for (uint32_t seed = 1; seed <= 3; ++seed) {
    SyntheticBoard b = make_board(9, 5, 0.48, 13.0, 60.0, -4.0, 0.001, 0.004);
    Result r = refine(b, seed);
    EXPECT_EQ(r.inner, 8 * 4);
    EXPECT_EQ(r.outer, 2 * 4);  // the outer columns' inner points (wide margin along i)
    EXPECT_LT(r.inner_rms, 0.004) << "seed " << seed;
    EXPECT_LT(r.outer_rms, 0.006) << "seed " << seed;
    EXPECT_LT(r.worst, 0.015) << "seed " << seed;
  }
}
