#include <cmath>

#include "cider/error.h"
#include "cider/opt/jde.h"
#include "cider/opt/lm.h"
#include "cider/opt/run.h"

namespace cider::opt {

namespace {
constexpr Termination kTerminations[] = {Termination::Converged,     Termination::Failed,
                                         Termination::MaxIterations, Termination::Stalled,
                                         Termination::TargetReached, Termination::StoppedByCheck,
                                         Termination::ImproperInput, Termination::NotRun};
}  // namespace

const char* to_string(Termination t) {
  switch (t) {
    case Termination::Converged: return "converged";
    case Termination::Failed: return "failed";
    case Termination::MaxIterations: return "max_iterations";
    case Termination::Stalled: return "stalled";
    case Termination::TargetReached: return "target_reached";
    case Termination::StoppedByCheck: return "stopped_by_check";
    case Termination::ImproperInput: return "improper_input";
    case Termination::NotRun: return "not_run";
  }
  return "?";
}

Termination parse_termination(const std::string& name, const std::string& source) {
  std::string names;
  for (Termination t : kTerminations) {
    if (name == to_string(t)) return t;
    names += std::string(names.empty() ? "" : ", ") + to_string(t);
  }
  throw Error(source, "unknown termination \"" + name + "\" (one of " + names + ")");
}

void BoxBounds::validate(const std::string& source) const {
  if (lo.size() != hi.size()) throw Error(source, "bounds: lower and upper have different sizes");
  if (lo.empty()) throw Error(source, "bounds: no parameters");
  for (size_t i = 0; i < lo.size(); ++i) {
    if (!std::isfinite(lo[i]) || !std::isfinite(hi[i]))
      throw Error(source, "bounds: parameter " + std::to_string(i) + " has a non-finite bound");
    if (lo[i] > hi[i])
      throw Error(source, "bounds: parameter " + std::to_string(i) + " has lower " + fmt(lo[i]) + " > upper " + fmt(hi[i]));
  }
}

bool BoxBounds::contains(const double* x) const {
  for (size_t i = 0; i < lo.size(); ++i)
    if (!(x[i] >= lo[i] && x[i] <= hi[i])) return false;
  return true;
}

void JdeSettings::validate(const std::string& source) const {
  if (population < 4) throw Error(source, "jDE population must be at least 4 (r1, r2, r3 distinct and != i)");
  if (max_generations < 0) throw Error(source, "jDE max_generations must be >= 0");
  if (stall_generations < 0) throw Error(source, "jDE stall_generations must be >= 0");
  if (!(tau1 >= 0 && tau1 <= 1 && tau2 >= 0 && tau2 <= 1)) throw Error(source, "jDE tau1, tau2 must be in [0, 1]");
  if (!(f_lower >= 0 && f_upper >= 0 && cr_init >= 0 && cr_init <= 1 && f_init >= 0))
    throw Error(source, "jDE F and CR settings out of range");
}

void LmSettings::validate(const std::string& source) const {
  if (max_iterations < 1) throw Error(source, "LM max_iterations must be >= 1");
  if (!(ftol >= 0 && xtol >= 0 && gtol >= 0)) throw Error(source, "LM tolerances must be >= 0");
}

}  // namespace cider::opt
