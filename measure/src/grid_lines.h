#pragma once
// Sub-pixel chessboard corners from the grid lines (calibration's accuracy-critical step;
// docs/calibration.md). Internal to cider_measure (OpenCV types); exposed for its tests.
#include <opencv2/core.hpp>
#include <vector>

namespace cider::grid_lines {

// Image position of continuous lattice coordinates (a, b) (corner (k, l) at (k, l)) of a
// row-major w x h lattice, extrapolated linearly from the nearest cell.
cv::Point2f grid_point(const std::vector<cv::Point2f>& c, int w, int h, double a, double b);

// Bilinear sample of a CV_64F image; false outside it.
bool sample(const cv::Mat& g, const cv::Point2d& p, double& v);

// Where a step edge crosses q + u n, |u| <= w (n unit), by the area rule; false without an
// edge of checker contrast inside the window.
bool edge_offset(const cv::Mat& g, const cv::Point2d& q, const cv::Point2d& n, double w, double& e);

// The CV_64F luminance `g` divided by the board's fitted illumination (quadratic in log);
// `c`: the board's whole corner lattice (nc x nr), whose cells are the squares.
cv::Mat flat_field(const cv::Mat& g, const std::vector<cv::Point2f>& c, int nc, int nr);

// The whole (nc + 2) x (nr + 2) lattice from the detector's nc x nr inner corners.
std::vector<cv::Point2f> extend_lattice(const std::vector<cv::Point2f>& inner, int nc, int nr);

enum class CornerSource : char { guess, detector, lines };

// Refines a board's whole corner lattice (nc x nr, outer ring included) in place to the
// intersections of its fitted grid lines; returns where each corner now comes from (`guess`:
// not to be used). margin_i, margin_j: the white margin's width in lattice spacings along i, j.
std::vector<CornerSource> refine_by_grid_lines(const cv::Mat& gray, std::vector<cv::Point2f>& c, int nc, int nr,
                                               double margin_i, double margin_j);

}  // namespace cider::grid_lines
