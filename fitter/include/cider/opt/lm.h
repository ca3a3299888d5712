#pragma once
// Levenberg-Marquardt for box-bounded least squares with an analytic Jacobian.
//
// levenberg_marquardt: projected LM on the normal equations (Nielsen's damping update and
// Jacobi column scaling, as Ceres' TinySolver): each step solves
// (J^T J + lambda diag(J^T J)) d = -J^T r in the scaled columns over the free
// parameters, where a parameter on a bound whose gradient points outward is held for that
// step, and a parameter the step would carry across a bound is pinned at that bound and the
// others solved again (so the trial is the damped model's minimiser on that face, not a
// clipped step); accepted when the actual reduction is positive against the linear model's
// prediction. J^T J is formed by column dot products (the Jacobian is column-major).
//
// levenberg_marquardt_eigen: Eigen's port of MINPACK's lmder (unsupported/Eigen/
// LevenbergMarquardt, More 1978) with bounds by the change of variables
// x = lo + (hi - lo)(1 + sin u)/2 (as MINUIT does). Kept as the reference it was measured
// against (`cider bench fit`): it stops in fewer iterations but short of the optimum (and
// stalls where the optimum lies on a bound: the transform's derivative vanishes there).
//
// Both hold parameters with lo == hi fixed.
#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <vector>

#include "cider/opt/run.h"

namespace cider::opt {

struct LmSettings {
  int max_iterations = 2000;
  // MINPACK's customary defaults: sqrt(machine epsilon).
  double ftol = 1.49e-8, xtol = 1.49e-8, gtol = 0;
  void validate(const std::string& source) const;
};

// residuals(x, r, jac): r has m entries; jac (column-major m x dim, as Eigen and Ceres'
// TinySolver) is null when only the residuals are wanted.
using Residuals = std::function<void(const double* x, double* r, double* jac)>;

// H = J^T J (both triangles) and g = J^T r from a column-major J (m x D), as
// levenberg_marquardt forms them: one dot product of two contiguous columns per entry,
// ~3x faster than Eigen's general matrix products at a few hundred rows and ~10 columns
// (`cider bench fit --parts lm` times both). H and g must be sized D x D and D.
void normal_equations(const Eigen::MatrixXd& J, const Eigen::VectorXd& r, Eigen::MatrixXd& H, Eigen::VectorXd& g);

// Minimises sum r^2 from x0 (clamped into the bounds). RunRecord::best is sum r^2.
RunRecord levenberg_marquardt(const Residuals& f, int m, const BoxBounds& bounds, const std::vector<double>& x0,
                              const LmSettings& settings);
RunRecord levenberg_marquardt_eigen(const Residuals& f, int m, const BoxBounds& bounds, const std::vector<double>& x0,
                                    const LmSettings& settings);

}  // namespace cider::opt
