#pragma once
// What every optimiser run reports (the same record for LM, jDE and CIDER).
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace cider::opt {

struct BoxBounds {
  std::vector<double> lo, hi;
  int dim() const { return int(lo.size()); }
  // Throws cider::Error when sizes differ, a bound is not finite or lo > hi (lo == hi is a
  // fixed parameter and allowed).
  void validate(const std::string& source) const;
  bool contains(const double* x) const;
};

// Why a run stopped (as Ceres' TerminationType); RunRecord::message says which test.
enum class Termination : uint8_t {
  Converged,       // a convergence test held (LM: ftol, xtol, gtol, zero residual, bounds hold every parameter)
  Failed,          // LM found no step it could solve for (singular even at the largest damping)
  MaxIterations,   // the iteration, generation or evaluation limit
  Stalled,         // DE: stall_generations generations without improvement
  TargetReached,   // DE: the objective reached the target
  StoppedByCheck,  // DE: the caller's per-generation check said stop
  ImproperInput,   // nothing to optimise: fewer residuals than free parameters, or none free
  NotRun,          // the caller did not run an optimiser (e.g. a texel with too few samples)
};
// snake_case names ("converged", "max_iterations", ...), as written in texels.csv.
const char* to_string(Termination t);
// The inverse; throws cider::Error(source, ...) naming the valid names.
Termination parse_termination(const std::string& name, const std::string& source);

struct RunRecord {
  std::vector<double> x;       // best point
  double best = 0;             // objective at x
  uint64_t evaluations = 0;    // objective evaluations (LM: residual + Jacobian evaluations)
  int iterations = 0;          // generations (DE) or iterations (LM)
  double seconds = 0;
  Termination termination = Termination::NotRun;
  std::string message;         // the test that stopped the run, in words

  // Best-so-far objective against evaluations, one point per improvement (anytime curve).
  std::vector<std::pair<uint64_t, double>> history;
};

}  // namespace cider::opt
