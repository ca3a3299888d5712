#include "grid_lines.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>

namespace cider::grid_lines {

namespace {
struct ImageLine {
  cv::Point2d point, dir;  // dir: unit
};

// Total-least-squares line through the edge points of a grid line: the edge crossings
// sampled every half pixel along each segment between consecutive corners (`along`), away
// from the corners (where the crossing line's edge enters the window). `across`: the
// smallest spacing to the neighbouring parallel line, which bounds the window.
bool fit_grid_line(const cv::Mat& g, const std::vector<cv::Point2d>& along, double across, ImageLine& line) {
  const double w = std::min(3.0, 0.45 * across);
  if (w < 1.5) return false;
  std::vector<cv::Point2d> edge;
  for (size_t k = 0; k + 1 < along.size(); ++k) {
    const cv::Point2d P = along[k], Q = along[k + 1];
    const double len = cv::norm(Q - P);
    const cv::Point2d t = (Q - P) / len, n(-t.y, t.x);
    const double margin = std::max(2.0, 0.25 * len);
    for (double s = margin; s <= len - margin + 1e-9; s += 0.5) {
      double e;
      if (edge_offset(g, P + s * t, n, w, e)) edge.push_back(P + s * t + e * n);
    }
  }
  if (edge.size() < 6) return false;
  cv::Point2d m(0, 0);
  for (const auto& p : edge) m += p;
  m *= 1.0 / double(edge.size());
  double sxx = 0, sxy = 0, syy = 0;
  for (const auto& p : edge) {
    const cv::Point2d d = p - m;
    sxx += d.x * d.x;
    sxy += d.x * d.y;
    syy += d.y * d.y;
  }
  const double angle = 0.5 * std::atan2(2 * sxy, sxx - syy);
  line = {m, {std::cos(angle), std::sin(angle)}};
  return true;
}

}  // namespace

// Image position of continuous corner-grid coordinates (a, b) (corner (k, l) at (k, l)),
// extrapolated linearly from the nearest cell of the detected grid.
cv::Point2f grid_point(const std::vector<cv::Point2f>& c, int w, int h, double a, double b) {
  int k = std::clamp(int(std::floor(a)), 0, w - 2), l = std::clamp(int(std::floor(b)), 0, h - 2);
  auto at = [&](int i, int j) { return c[size_t(j) * w + i]; };
  float fa = float(a - k), fb = float(b - l);
  return (1 - fa) * (1 - fb) * at(k, l) + fa * (1 - fb) * at(k + 1, l) + (1 - fa) * fb * at(k, l + 1) + fa * fb * at(k + 1, l + 1);
}

// Bilinear sample; false outside the image.
bool sample(const cv::Mat& g, const cv::Point2d& p, double& v) {
  const int x0 = int(std::floor(p.x)), y0 = int(std::floor(p.y));
  if (x0 < 0 || y0 < 0 || x0 + 1 >= g.cols || y0 + 1 >= g.rows) return false;
  const double fx = p.x - x0, fy = p.y - y0;
  v = (1 - fx) * (1 - fy) * g.at<double>(y0, x0) + fx * (1 - fy) * g.at<double>(y0, x0 + 1) +
      (1 - fx) * fy * g.at<double>(y0 + 1, x0) + fx * fy * g.at<double>(y0 + 1, x0 + 1);
  return true;
}

// Where an edge crosses the segment q + u n, |u| <= w, by the area rule: with plateaus L
// (u < e) and R (u > e) the profile integrates to L (e + w) + R (w - e) for any blur that
// preserves integrals (the pixel footprint's box filter), whatever the edge's sub-pixel
// phase. False when the window leaves the image, has no contrast (the checker's is 20:1; a
// white square against the white margin, on the outer lattice lines, has none), or the edge
// is not inside.
bool edge_offset(const cv::Mat& g, const cv::Point2d& q, const cv::Point2d& n, double w, double& e) {
  constexpr double plateau = 0.75;
  // The trapezoid rule must span exactly [-w, w]: a window a fraction of a step short loses
  // that much of one plateau's area, which moves the edge by about that fraction (up to
  // ~0.1 px) towards the short side when that side is the light one, and hardly at all when
  // it is the dark one, so a grid line's segments alternated (measured on the foreshortened
  // boards, where w < 3 px is not a multiple of the step).
  const int steps = int(std::ceil(2 * w / 0.125));
  const double du = 2 * w / steps;
  double area = 0, left = 0, right = 0, prev = 0;
  int nl = 0, nr = 0;
  for (int k = 0; k <= steps; ++k) {
    const double u = -w + k * du;
    double v;
    if (!sample(g, q + u * n, v)) return false;
    if (k > 0) area += 0.5 * (v + prev) * du;
    prev = v;
    if (u <= -w + plateau + 1e-9) left += v, ++nl;
    if (u >= w - plateau - 1e-9) right += v, ++nr;
  }
  left /= nl;
  right /= nr;
  if (!(std::abs(left - right) > 0.5 * (std::abs(left) + std::abs(right)))) return false;
  e = (area - w * (left + right)) / (left - right);
  return std::abs(e) <= w - plateau;
}

// The board's luminance divided by its illumination. The area rule assumes flat plateaus;
// the lamp's irradiance (cos / d^2) instead varies across a face, by up to ~0.5% per pixel
// on oblique faces, and a plateau gradient g (relative, per pixel, across the edge) moves
// the area rule's edge by g (w^2/2 - 0.375 w) ~ 3.4 g px towards the brighter side: every
// grid line of a face shifts the same way (measured before this correction: 0.004-0.03 px
// board-wide shifts towards the lamp, docs/calibration.md). The illumination of a planar
// Lambertian face is smooth in the image, so a quadratic in the image coordinates fitted to
// the log luminance at every square's centre (one offset for the dark squares' albedo)
// models it; dividing it out leaves the steps the area rule expects. `c`: the board's whole
// corner lattice (nc x nr), so its cells are the squares.
cv::Mat flat_field(const cv::Mat& g, const std::vector<cv::Point2f>& c, int nc, int nr) {
  struct Sample {
    double x, y, log_v;
    int parity;
  };
  std::vector<Sample> samples;
  double cx = 0, cy = 0;
  for (const auto& p : c) cx += p.x, cy += p.y;
  cx /= double(c.size());
  cy /= double(c.size());
  const double scale = 1.0 / std::max(1.0, 0.5 * double(cv::norm(c.front() - c.back())));
  for (int j = 0; j + 1 < nr; ++j)
    for (int i = 0; i + 1 < nc; ++i) {  // the square between lattice corners (i, j) and (i + 1, j + 1)
      const cv::Point2f q = grid_point(c, nc, nr, i + 0.5, j + 0.5);
      double sum = 0;
      int n = 0;
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          double v;
          if (sample(g, cv::Point2d(q.x + 0.5 * dx, q.y + 0.5 * dy), v)) sum += v, ++n;
        }
      if (n == 9 && sum > 0) samples.push_back({(q.x - cx) * scale, (q.y - cy) * scale, std::log(sum / 9), (i + j) % 2});
    }
  if (samples.size() < 12) return g;
  // log v = a0 + a1 x + a2 y + a3 x^2 + a4 x y + a5 y^2 + a6 [parity 1]
  cv::Mat A(int(samples.size()), 7, CV_64F), b(int(samples.size()), 1, CV_64F), a;
  for (size_t k = 0; k < samples.size(); ++k) {
    const Sample& s = samples[k];
    const double row[7] = {1, s.x, s.y, s.x * s.x, s.x * s.y, s.y * s.y, double(s.parity)};
    for (int q = 0; q < 7; ++q) A.at<double>(int(k), q) = row[q];
    b.at<double>(int(k)) = s.log_v;
  }
  if (!cv::solve(A, b, a, cv::DECOMP_SVD)) return g;
  const double* k = a.ptr<double>();
  cv::Mat out(g.rows, g.cols, CV_64F);
  for (int r = 0; r < g.rows; ++r)
    for (int col = 0; col < g.cols; ++col) {
      const double x = (col - cx) * scale, y = (r - cy) * scale;
      out.at<double>(r, col) = g.at<double>(r, col) * std::exp(-(k[1] * x + k[2] * y + k[3] * x * x + k[4] * x * y + k[5] * y * y));
    }
  return out;
}

// The board's whole corner lattice, (nc + 2) x (nr + 2), from the detector's inner corners
// (nc x nr): the outer ring where the homography of the inner corners puts it (the board is
// planar), a first guess for the grid lines' fit. Extrapolating the nearest cell instead
// amplified the detector's 0.1-0.2 px errors to over 1 px at the lattice's corners.
std::vector<cv::Point2f> extend_lattice(const std::vector<cv::Point2f>& inner, int nc, int nr) {
  std::vector<cv::Point2f> ideal, out;
  for (int j = 0; j < nr; ++j)
    for (int i = 0; i < nc; ++i) ideal.emplace_back(float(i), float(j));
  const cv::Mat H = inner.size() >= 4 ? cv::findHomography(ideal, inner, 0) : cv::Mat();
  for (int j = -1; j <= nr; ++j)
    for (int i = -1; i <= nc; ++i) {
      if (i >= 0 && j >= 0 && i < nc && j < nr) {
        out.push_back(inner[size_t(j) * nc + i]);
      } else if (!H.empty()) {
        std::vector<cv::Point2f> p{{float(i), float(j)}}, q;
        cv::perspectiveTransform(p, q, H);
        out.push_back(q[0]);
      } else {
        out.push_back(grid_point(inner, nc, nr, i, j));
      }
    }
  return out;
}

// Refines a board's corner lattice (row-major, nc per row, nr rows; the outer ring where the
// squares meet the white margin included) as the intersections of its grid lines, each
// fitted to the edge points along its whole length: the image of a planar grid line is
// straight (pinhole), so every edge pixel between the corners constrains it (the outer lines
// have edges along their dark squares only). Against findChessboardCornersSB's own
// refinement this took the corner error against the truth from 0.03-0.06 px to 0.006 px on
// the default rig (docs/calibration.md); the outer ring widens the target a camera sees by
// two squares in each direction. A corner whose lines cannot be fitted, or whose fitted
// position is more than 1 px from the first guess, keeps its previous source: `guess` for
// the extrapolated outer ring (not to be used), `detector` for the inner corners.
// `margin_i`, `margin_j`: the white margin's width in lattice spacings along i and j; an
// outer line's window must stay inside it (beyond is the face's edge).
std::vector<CornerSource> refine_by_grid_lines(const cv::Mat& gray, std::vector<cv::Point2f>& c, int nc, int nr,
                                               double margin_i, double margin_j) {
  std::vector<CornerSource> source(c.size(), CornerSource::detector);
  for (int j = 0; j < nr; ++j)
    for (int i = 0; i < nc; ++i)
      if (i == 0 || j == 0 || i == nc - 1 || j == nr - 1) source[size_t(j) * nc + i] = CornerSource::guess;
  const cv::Mat g = flat_field(gray, c, nc, nr);
  auto at = [&](int i, int j) { return cv::Point2d(c[size_t(j) * nc + i]); };
  // A family of parallel grid lines: line l through corners corner(l, 0 .. n_along - 1).
  auto fit_family = [&](int n_lines, int n_along, double margin, auto corner, std::vector<ImageLine>& lines,
                        std::vector<char>& ok) {
    lines.resize(n_lines);
    ok.assign(n_lines, 0);
    for (int l = 0; l < n_lines; ++l) {
      std::vector<cv::Point2d> along;
      double across = 1e300;
      for (int k = 0; k < n_along; ++k) {
        along.push_back(corner(l, k));
        if (l > 0) across = std::min(across, cv::norm(corner(l, k) - corner(l - 1, k)));
        if (l + 1 < n_lines) across = std::min(across, cv::norm(corner(l, k) - corner(l + 1, k)));
      }
      if (l == 0 || l + 1 == n_lines) across *= std::min(1.0, margin);
      ok[l] = fit_grid_line(g, along, across, lines[l]);
    }
  };
  std::vector<ImageLine> row, col;
  std::vector<char> row_ok, col_ok;
  fit_family(nr, nc, margin_j, [&](int j, int i) { return at(i, j); }, row, row_ok);
  fit_family(nc, nr, margin_i, [&](int i, int j) { return at(i, j); }, col, col_ok);
  std::vector<cv::Point2f> refined = c;
  for (int j = 0; j < nr; ++j)
    for (int i = 0; i < nc; ++i) {
      if (!row_ok[j] || !col_ok[i]) continue;
      const ImageLine &a = row[j], &b = col[i];
      const double det = b.dir.x * a.dir.y - a.dir.x * b.dir.y;  // a.p + s a.d = b.p + t b.d
      if (std::abs(det) < 1e-3) continue;
      const cv::Point2d d = b.point - a.point;
      const double s = (b.dir.x * d.y - b.dir.y * d.x) / det;
      const cv::Point2d x = a.point + s * a.dir;
      if (cv::norm(x - at(i, j)) > 1.0) continue;
      refined[size_t(j) * nc + i] = cv::Point2f(float(x.x), float(x.y));
      source[size_t(j) * nc + i] = CornerSource::lines;
    }
  // The board is planar, so its lattice is exactly a homography of the ideal grid: the outer
  // ring must agree with the one the inner corners give, within 3x their own scatter about it
  // and at least 0.05 px (on the default rig's noise-free renders the outer corners sit
  // 0.006 px (median), 0.015 px (90th percentile) from it; an outer line pulled by the face's
  // edge sat 0.5 px off before its window was kept inside the margin).
  std::vector<cv::Point2f> ideal, seen;
  for (int j = 1; j + 1 < nr; ++j)
    for (int i = 1; i + 1 < nc; ++i)
      if (source[size_t(j) * nc + i] == CornerSource::lines) {
        ideal.emplace_back(float(i), float(j));
        seen.push_back(refined[size_t(j) * nc + i]);
      }
  if (ideal.size() >= 8) {
    const cv::Mat H = cv::findHomography(ideal, seen, 0);
    double tolerance = 1e300;
    if (!H.empty()) {
      std::vector<cv::Point2f> fitted;
      cv::perspectiveTransform(ideal, fitted, H);
      double se = 0;
      for (size_t k = 0; k < fitted.size(); ++k) se += std::pow(cv::norm(fitted[k] - seen[k]), 2);
      tolerance = std::max(0.05, 3 * std::sqrt(se / double(fitted.size())));
    }
    for (int j = 0; j < nr; ++j)
      for (int i = 0; i < nc; ++i) {
        const size_t k = size_t(j) * nc + i;
        if (source[k] != CornerSource::lines || !(i == 0 || j == 0 || i == nc - 1 || j == nr - 1)) continue;
        std::vector<cv::Point2f> p{{float(i), float(j)}}, q;
        if (!H.empty()) cv::perspectiveTransform(p, q, H);
        const double off = H.empty() ? 1e300 : cv::norm(q[0] - refined[k]);
        if (off > tolerance) source[k] = CornerSource::guess;
      }
  } else {
    for (int j = 0; j < nr; ++j)
      for (int i = 0; i < nc; ++i)
        if (i == 0 || j == 0 || i == nc - 1 || j == nr - 1) source[size_t(j) * nc + i] = CornerSource::guess;
  }
  c = std::move(refined);
  return source;
}

}  // namespace cider::grid_lines
