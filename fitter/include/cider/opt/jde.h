#pragma once
// jDE: self-adaptive differential evolution (Brest, Greiner, Boskovic, Mernik, Zumer 2006,
// "Self-adapting control parameters in differential evolution", IEEE TEC 10(6)).
//
// DE/rand/1/bin. For each target i: r1, r2, r3 distinct and different from i; every
// individual carries its own F and CR (initially 0.5 and 0.9); before building its trial,
// with probability tau1 a new F = F_l + rand * F_u (0.1 + 0.9 rand), with probability tau2 a
// new CR = rand; the mutant v = x_r1 + F (x_r2 - x_r3); binomial crossover with one
// component (j_rand) always from v; greedy selection: the trial replaces the target if
// f(trial) <= f(target), and only then are the new F and CR kept.
//
// Replacement is generational: all trials of a generation are built from the population
// of the previous one (as in Brest et al.), then selection is applied.
// Bounds: a trial component outside [lo, hi] is redrawn uniformly between the violated bound
// and the target's value (the target is inside, so the result is too).
// Stopping: max_generations, or stall_generations generations without a strict improvement
// of the best, or best <= target.
#include <cstdint>
#include <functional>
#include <limits>
#include <vector>

#include "cider/opt/run.h"

namespace cider::opt {

struct JdeSettings {
  int population = 120;
  int max_generations = 2000;
  int stall_generations = 200;  // 0 = never stop for stalling
  double tau1 = 0.1, tau2 = 0.1;
  double f_lower = 0.1, f_upper = 0.9;
  double f_init = 0.5, cr_init = 0.9;
  double target = -std::numeric_limits<double>::infinity();
  bool record_history = true;
  void validate(const std::string& source) const;
};

using Objective = std::function<double(const double* x)>;

// What a run did with its injected individuals (CIDER's cases), for the analysis in
// `cider bench fit --parts cider`. Descent follows the base vector (x_r1 of the mutant,
// which carries the trial's position; the difference vector only moves it).
struct InjectionTrace {
  std::vector<double> injected_objective, random_objective;  // the initial population's
  int generations = 0;
  int best_descends_from_case = 0;  // generations whose best individual descends from a case
  bool final_best_descends_from_case = false;
  // The last generation whose best improved by more than 1e-6 relative (later improvements
  // are the last digits: what the stall counter keeps waiting on).
  int last_significant_improvement = 0;
};

// Called after every generation with its number (from 1), the best point and its objective;
// returning false stops the run (Termination::StoppedByCheck): a caller's own criterion.
using GenerationCheck = std::function<bool(int generation, const double* best_x, double best)>;

// `injected` individuals (clamped into the bounds) replace the first ones of the random
// initial population: this is how CIDER seeds jDE from its case base.
RunRecord jde(const Objective& f, const BoxBounds& bounds, const JdeSettings& settings, uint64_t seed,
              const std::vector<std::vector<double>>& injected = {}, InjectionTrace* trace = nullptr,
              const GenerationCheck& check = {});

}  // namespace cider::opt
