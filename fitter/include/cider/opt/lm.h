#pragma once
// Levenberg-Marquardt for box-bounded least squares, on Eigen's port of MINPACK's lmder
// (unsupported/Eigen/LevenbergMarquardt, More 1978) with an analytic Jacobian.
// Bounds are enforced by the smooth change of variables x = lo + (hi - lo)(1 + sin u)/2
// (as MINUIT does); parameters with lo == hi are held fixed.
#include <cstdint>
#include <functional>
#include <vector>

#include "cider/opt/run.h"

namespace cider::opt {

struct LmSettings {
  int max_iterations = 2000;
  double ftol = 1e-12, xtol = 1e-12, gtol = 0;
  void validate(const std::string& source) const;
};

// residuals(x, r, jac): r has m entries; jac (row-major m x dim) is null when only the
// residuals are wanted.
using Residuals = std::function<void(const double* x, double* r, double* jac)>;

// Minimises sum r^2 from x0 (clamped into the bounds). RunRecord::best is sum r^2.
RunRecord levenberg_marquardt(const Residuals& f, int m, const BoxBounds& bounds, const std::vector<double>& x0,
                              const LmSettings& settings);

}  // namespace cider::opt
