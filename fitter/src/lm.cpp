#include "cider/opt/lm.h"

#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <unsupported/Eigen/LevenbergMarquardt>

namespace cider::opt {
namespace {

// The problem in unbounded variables u: x = lo + (hi - lo)(1 + sin u)/2 for the free
// parameters; fixed ones (lo == hi) are not variables at all.
struct BoundedFunctor : Eigen::DenseFunctor<double> {
  const Residuals& f;
  const BoxBounds& b;
  std::vector<int> free;  // indices of free parameters
  std::vector<double> x_full;
  mutable std::vector<double> x_buf, jac_buf;
  mutable uint64_t evaluations = 0;

  BoundedFunctor(const Residuals& f_, int m, const BoxBounds& b_, std::vector<int> free_, std::vector<double> x0)
      : Eigen::DenseFunctor<double>(int(free_.size()), m), f(f_), b(b_), free(std::move(free_)), x_full(std::move(x0)) {}

  void to_x(const InputType& u, std::vector<double>& x) const {
    x = x_full;
    for (size_t k = 0; k < free.size(); ++k) {
      int j = free[k];
      x[j] = b.lo[j] + (b.hi[j] - b.lo[j]) * (1.0 + std::sin(u[k])) * 0.5;
    }
  }
  int operator()(const InputType& u, ValueType& fvec) const {
    to_x(u, x_buf);
    f(x_buf.data(), fvec.data(), nullptr);
    ++evaluations;
    return 0;
  }
  int df(const InputType& u, JacobianType& fjac) const {
    to_x(u, x_buf);
    const int m = values(), D = int(x_full.size());
    jac_buf.resize(size_t(m) * D);
    std::vector<double> r(m);
    f(x_buf.data(), r.data(), jac_buf.data());
    ++evaluations;
    for (size_t k = 0; k < free.size(); ++k) {
      int j = free[k];
      double scale = (b.hi[j] - b.lo[j]) * std::cos(u[k]) * 0.5;
      for (int i = 0; i < m; ++i) fjac(i, k) = jac_buf[size_t(i) * D + j] * scale;
    }
    return 0;
  }
};

const char* status_name(Eigen::LevenbergMarquardtSpace::Status s) {
  using namespace Eigen::LevenbergMarquardtSpace;
  switch (s) {
    case ImproperInputParameters: return "improper_input (fewer residuals than parameters?)";
    case RelativeReductionTooSmall: return "converged: relative reduction below ftol";
    case RelativeErrorTooSmall: return "converged: relative step below xtol";
    case RelativeErrorAndReductionTooSmall: return "converged: ftol and xtol";
    case CosinusTooSmall: return "converged: gradient orthogonal to residuals (gtol)";
    case TooManyFunctionEvaluation: return "max_evaluations";
    case FtolTooSmall: return "ftol too small: no further reduction possible";
    case XtolTooSmall: return "xtol too small: no further improvement possible";
    case GtolTooSmall: return "gtol too small: residuals orthogonal to the Jacobian";
    case UserAsked: return "user_asked";
    default: return "unknown";
  }
}

}  // namespace

RunRecord levenberg_marquardt(const Residuals& f, int m, const BoxBounds& bounds, const std::vector<double>& x0,
                              const LmSettings& s) {
  bounds.validate("levenberg_marquardt");
  s.validate("levenberg_marquardt");
  auto t0 = std::chrono::steady_clock::now();
  const int D = bounds.dim();
  std::vector<double> x(D);
  std::vector<int> free;
  for (int j = 0; j < D; ++j) {
    x[j] = std::clamp(j < int(x0.size()) ? x0[j] : bounds.lo[j], bounds.lo[j], bounds.hi[j]);
    if (bounds.hi[j] > bounds.lo[j]) free.push_back(j);
  }
  RunRecord rec;
  auto sum_sq = [&](const std::vector<double>& xx) {
    std::vector<double> r(m);
    f(xx.data(), r.data(), nullptr);
    double e = 0;
    for (double v : r) e += v * v;
    return e;
  };
  if (free.empty() || m < int(free.size())) {
    rec.x = x;
    rec.best = sum_sq(x);
    rec.evaluations = 1;
    rec.stop_reason = free.empty() ? "no free parameters" : "improper_input: fewer residuals than free parameters";
    rec.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return rec;
  }
  BoundedFunctor functor(f, m, bounds, free, x);
  Eigen::VectorXd u(free.size());
  for (size_t k = 0; k < free.size(); ++k) {
    int j = free[k];
    double t = 2.0 * (x[j] - bounds.lo[j]) / (bounds.hi[j] - bounds.lo[j]) - 1.0;
    u[k] = std::asin(std::clamp(t, -1.0, 1.0));
  }
  Eigen::LevenbergMarquardt<BoundedFunctor> lm(functor);
  lm.setFtol(s.ftol);
  lm.setXtol(s.xtol);
  lm.setGtol(s.gtol);
  lm.setMaxfev(Eigen::Index(s.max_iterations) * 20 + 100);
  auto status = lm.minimizeInit(u);
  int it = 0;
  if (status != Eigen::LevenbergMarquardtSpace::ImproperInputParameters) {
    do {
      status = lm.minimizeOneStep(u);
      ++it;
    } while (status == Eigen::LevenbergMarquardtSpace::Running && it < s.max_iterations);
  }
  functor.to_x(u, rec.x);
  rec.best = sum_sq(rec.x);
  rec.evaluations = functor.evaluations + 1;
  rec.iterations = it;
  rec.stop_reason = status == Eigen::LevenbergMarquardtSpace::Running ? "max_iterations" : status_name(status);
  rec.history.push_back({rec.evaluations, rec.best});
  rec.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return rec;
}

}  // namespace cider::opt
