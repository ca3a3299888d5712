#include "cider/opt/lm.h"

#include <Eigen/Core>
#include <Eigen/Dense>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <unsupported/Eigen/LevenbergMarquardt>

#include "cider/files.h"
#include "lm_kernels.h"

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
      for (int i = 0; i < m; ++i) fjac(i, k) = jac_buf[size_t(j) * m + i] * scale;
    }
    return 0;
  }
};

void set_stop(RunRecord& rec, Termination t, const char* message) {
  rec.termination = t;
  rec.message = message;
}

void set_eigen_stop(RunRecord& rec, Eigen::LevenbergMarquardtSpace::Status s) {
  using namespace Eigen::LevenbergMarquardtSpace;
  switch (s) {
    case Running: return set_stop(rec, Termination::MaxIterations, "iteration limit");
    case ImproperInputParameters: return set_stop(rec, Termination::ImproperInput, "fewer residuals than parameters?");
    case RelativeReductionTooSmall: return set_stop(rec, Termination::Converged, "relative reduction below ftol");
    case RelativeErrorTooSmall: return set_stop(rec, Termination::Converged, "relative step below xtol");
    case RelativeErrorAndReductionTooSmall: return set_stop(rec, Termination::Converged, "ftol and xtol");
    case CosinusTooSmall: return set_stop(rec, Termination::Converged, "gradient orthogonal to residuals (gtol)");
    case TooManyFunctionEvaluation: return set_stop(rec, Termination::MaxIterations, "evaluation limit");
    case FtolTooSmall: return set_stop(rec, Termination::Converged, "ftol too small: no further reduction possible");
    case XtolTooSmall: return set_stop(rec, Termination::Converged, "xtol too small: no further improvement possible");
    case GtolTooSmall: return set_stop(rec, Termination::Converged, "gtol too small: residuals orthogonal to the Jacobian");
    case UserAsked: return set_stop(rec, Termination::StoppedByCheck, "user asked");
    default: return set_stop(rec, Termination::Failed, "unknown MINPACK status");
  }
}

}  // namespace

RunRecord levenberg_marquardt_eigen(const Residuals& f, int m, const BoxBounds& bounds, const std::vector<double>& x0,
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
    set_stop(rec, Termination::ImproperInput, free.empty() ? "no free parameters" : "fewer residuals than free parameters");
    rec.seconds = seconds_since(t0);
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
  set_eigen_stop(rec, status);
  rec.history.push_back({rec.evaluations, rec.best});
  rec.seconds = seconds_since(t0);
  return rec;
}

void normal_equations(const Eigen::MatrixXd& J, const Eigen::VectorXd& r, Eigen::MatrixXd& H, Eigen::VectorXd& g) {
  column_normal_equations(size_t(J.rows()), size_t(J.cols()), J.data(), r.data(), H.data(), g.data());
}

// One function on purpose (as MINPACK's lmder and Ceres' TinySolver): the iteration's state
// (x, r, J, the normal equations, lambda, nu, the pinned set) is shared by every step of it.
RunRecord levenberg_marquardt(const Residuals& f, int m, const BoxBounds& bounds, const std::vector<double>& x0,
                              const LmSettings& s) {
  bounds.validate("levenberg_marquardt");
  s.validate("levenberg_marquardt");
  auto t0 = std::chrono::steady_clock::now();
  const int D = bounds.dim();
  RunRecord rec;
  Eigen::VectorXd x(D), lo(D), hi(D);
  for (int j = 0; j < D; ++j) {
    lo[j] = bounds.lo[j];
    hi[j] = bounds.hi[j];
    x[j] = std::clamp(j < int(x0.size()) ? x0[j] : lo[j], lo[j], hi[j]);
  }
  auto finish = [&](Termination why, const char* message, double E, int it) {
    rec.x.assign(x.data(), x.data() + D);
    rec.best = E;
    rec.iterations = it;
    set_stop(rec, why, message);
    if (rec.history.empty() || rec.history.back().first != rec.evaluations) rec.history.push_back({rec.evaluations, E});
    rec.seconds = seconds_since(t0);
    return rec;
  };
  Eigen::MatrixXd J(m, D);  // column-major, as the callback writes it
  Eigen::VectorXd r(m), r_new(m);
  f(x.data(), r.data(), J.data());
  ++rec.evaluations;
  double E = r.squaredNorm();
  rec.history.push_back({rec.evaluations, E});  // best so far, after every accepted step (anytime curves)
  if (m < D) return finish(Termination::ImproperInput, "fewer residuals than parameters", E, 0);
  Eigen::MatrixXd H(D, D), A(D, D), damped(D, D);
  Eigen::VectorXd g(D);  // gradient of E/2
  normal_equations(J, r, H, g);
  // Jacobi scaling from the first Jacobian (as Ceres' TinySolver): the damping acts on the
  // columns scaled by 1 / (1 + |J_j|), with the scaled diagonal kept in [1e-6, 1e32].
  Eigen::VectorXd scale(D);
  for (int j = 0; j < D; ++j) scale[j] = 1.0 / (1.0 + std::sqrt(H(j, j)));
  double lambda = 1e-4, nu = 2.0;
  Eigen::VectorXd x_new(D), step(D), b(D), d(D);
  Eigen::LDLT<Eigen::MatrixXd> ldlt(D);
  // Per parameter: free, or pinned to move by exactly step[j] (0 when held on its bound or
  // fixed; bound - x when the step would have crossed the bound).
  std::vector<char> pinned(D);
  for (int it = 0; it < s.max_iterations; ++it) {
    if (!(E > 0)) return finish(Termination::Converged, "zero residual", E, it);
    // Held: fixed, or on a bound that the descent direction -g leaves.
    double gmax = 0;
    int n_free = 0;
    step.setZero();
    for (int j = 0; j < D; ++j) {
      pinned[j] = hi[j] <= lo[j] || (x[j] <= lo[j] && g[j] > 0) || (x[j] >= hi[j] && g[j] < 0);
      if (!pinned[j]) {
        ++n_free;
        gmax = std::max(gmax, std::abs(g[j]));
      }
    }
    if (n_free == 0) return finish(Termination::Converged, "every parameter held by its bound", E, it);
    if (gmax <= s.gtol) return finish(Termination::Converged, "gradient below gtol", E, it);
    // The damped step over the free parameters, given the pinned ones' moves; a free
    // parameter the step would take out of the box is pinned at that bound and the rest
    // solved again, so the trial point is the model's minimiser on that face rather than a
    // clipped step (which the linear model mispredicts; docs/fitting.md).
    // The scaled, damped system (Marquardt damping by the scaled diag(J^T J), kept away from
    // 0 for dead parameters and from infinity); each pass below pins rows and columns of a copy.
    for (int a = 0; a < D; ++a) {
      for (int c = 0; c < D; ++c) damped(a, c) = H(a, c) * scale[a] * scale[c];
      damped(a, a) += lambda * std::clamp(damped(a, a), 1e-6, 1e32);
    }
    bool solved = false;
    for (int pass = 0; pass <= D; ++pass) {
      A = damped;
      for (int a = 0; a < D; ++a) {
        b[a] = -g[a] * scale[a];
        if (pinned[a]) continue;
        for (int c = 0; c < D; ++c)
          if (pinned[c]) b[a] -= A(a, c) * step[c] / scale[c];
      }
      for (int a = 0; a < D; ++a)
        if (pinned[a]) {
          A.row(a).setZero();
          A.col(a).setZero();
          A(a, a) = 1.0;
          b[a] = step[a] / scale[a];
        }
      ldlt.compute(A);
      d = ldlt.solve(b);
      if (ldlt.info() != Eigen::Success || !d.allFinite()) break;
      bool crossed = false;
      for (int j = 0; j < D; ++j) {
        if (pinned[j]) continue;
        step[j] = d[j] * scale[j];
        if (x[j] + step[j] < lo[j] || x[j] + step[j] > hi[j]) {
          step[j] = (x[j] + step[j] < lo[j] ? lo[j] : hi[j]) - x[j];
          pinned[j] = 1;
          crossed = true;
        }
      }
      if (!crossed) {
        solved = true;
        break;
      }
    }
    if (!solved || step.squaredNorm() == 0) {
      lambda *= nu;
      nu *= 2;
      if (lambda > 1e32) return finish(Termination::Failed, "singular: no descent step found", E, it);
      continue;
    }
    for (int j = 0; j < D; ++j) x_new[j] = std::clamp(x[j] + step[j], lo[j], hi[j]);
    step = x_new - x;
    if (step.norm() <= s.xtol * (x.norm() + s.xtol)) return finish(Termination::Converged, "relative step below xtol", E, it);
    f(x_new.data(), r_new.data(), nullptr);
    ++rec.evaluations;
    double E_new = r_new.squaredNorm();
    // E - |r + J step|^2, in parameter space.
    double predicted = -(2.0 * g.dot(step) + step.dot(H * step));
    double rho = predicted > 0 ? (E - E_new) / predicted : -1;
    if (std::isfinite(E_new) && E_new < E && rho > 0) {
      double reduction = E - E_new;
      x = x_new;
      f(x.data(), r.data(), J.data());
      ++rec.evaluations;
      E = r.squaredNorm();
      rec.history.push_back({rec.evaluations, E});
      normal_equations(J, r, H, g);
      lambda *= std::max(1.0 / 3.0, 1.0 - std::pow(2.0 * rho - 1.0, 3));
      nu = 2.0;
      if (reduction <= s.ftol * E_new) return finish(Termination::Converged, "relative reduction below ftol", E, it + 1);
    } else {
      lambda *= nu;
      nu *= 2;
      if (lambda > 1e32) return finish(Termination::Converged, "no further reduction possible", E, it + 1);
    }
  }
  return finish(Termination::MaxIterations, "iteration limit", E, s.max_iterations);
}

}  // namespace cider::opt
