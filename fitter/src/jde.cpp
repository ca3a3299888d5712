#include "cider/opt/jde.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "cider/files.h"
#include "cider/rng.h"

namespace cider::opt {

// One function on purpose: the generation loop of Brest et al. (2006) reads as the paper's
// pseudocode, and its state (population, F, CR, fitness, stall count) is shared by every step.
RunRecord jde(const Objective& f, const BoxBounds& bounds, const JdeSettings& s, uint64_t seed,
              const std::vector<std::vector<double>>& injected, InjectionTrace* trace,
              const GenerationCheck& check) {
  bounds.validate("jde");
  s.validate("jde");
  auto t0 = std::chrono::steady_clock::now();
  const int D = bounds.dim(), NP = s.population;
  Rng rng(hash_ids({seed, 0x6a4445ull}));
  auto uniform = [&] { return rng.uniform(); };
  auto below = [&](int n) { return std::min(n - 1, int(rng.uniform() * n)); };  // integer in [0, n)

  std::vector<double> pop(size_t(NP) * D), trial_pop(size_t(NP) * D), fit(NP), trial_fit(NP);
  std::vector<double> F(NP, s.f_init), CR(NP, s.cr_init), trial_F(NP), trial_CR(NP);
  for (int i = 0; i < NP; ++i)
    for (int j = 0; j < D; ++j) pop[size_t(i) * D + j] = bounds.lo[j] + uniform() * (bounds.hi[j] - bounds.lo[j]);
  for (size_t k = 0; k < injected.size() && int(k) < NP; ++k)
    for (int j = 0; j < D; ++j)
      pop[k * D + j] = std::clamp(j < int(injected[k].size()) ? injected[k][j] : pop[k * D + j], bounds.lo[j], bounds.hi[j]);

  RunRecord rec;
  int best_i = 0;
  const int n_injected = int(std::min(injected.size(), size_t(NP)));
  for (int i = 0; i < NP; ++i) {
    fit[i] = f(&pop[size_t(i) * D]);
    ++rec.evaluations;
    if (fit[i] < fit[best_i]) best_i = i;
    if (trace) (i < n_injected ? trace->injected_objective : trace->random_objective).push_back(fit[i]);
  }
  std::vector<uint8_t> from_case(NP, 0), trial_from_case(NP, 0);
  for (int i = 0; i < n_injected; ++i) from_case[i] = 1;
  double best = fit[best_i], last_significant = best;
  if (s.record_history) rec.history.push_back({rec.evaluations, best});
  int stall = 0, g = 0;
  rec.termination = Termination::MaxIterations;
  rec.message = "generation limit";
  for (g = 0; g < s.max_generations; ++g) {
    if (best <= s.target) {
      rec.termination = Termination::TargetReached;
      rec.message = "objective at or below the target";
      break;
    }
    if (s.stall_generations > 0 && stall >= s.stall_generations) {
      rec.termination = Termination::Stalled;
      rec.message = "no improvement for stall_generations generations";
      break;
    }
    // Build and evaluate all trials from the current population (generational).
    for (int i = 0; i < NP; ++i) {
      double Fi = uniform() < s.tau1 ? s.f_lower + uniform() * s.f_upper : F[i];
      double CRi = uniform() < s.tau2 ? uniform() : CR[i];
      int r1, r2, r3;
      do r1 = below(NP); while (r1 == i);
      do r2 = below(NP); while (r2 == i || r2 == r1);
      do r3 = below(NP); while (r3 == i || r3 == r1 || r3 == r2);
      const double *x1 = &pop[size_t(r1) * D], *x2 = &pop[size_t(r2) * D], *x3 = &pop[size_t(r3) * D];
      const double* xi = &pop[size_t(i) * D];
      double* u = &trial_pop[size_t(i) * D];
      int jrand = below(D);
      for (int j = 0; j < D; ++j) {
        if (uniform() <= CRi || j == jrand) {
          double v = x1[j] + Fi * (x2[j] - x3[j]);
          if (v < bounds.lo[j]) v = bounds.lo[j] + uniform() * (xi[j] - bounds.lo[j]);
          else if (v > bounds.hi[j]) v = bounds.hi[j] - uniform() * (bounds.hi[j] - xi[j]);
          u[j] = v;
        } else {
          u[j] = xi[j];
        }
      }
      trial_F[i] = Fi;
      trial_CR[i] = CRi;
      trial_from_case[i] = from_case[r1];
      trial_fit[i] = f(u);
      ++rec.evaluations;
    }
    bool improved = false;
    for (int i = 0; i < NP; ++i) {
      if (trial_fit[i] <= fit[i]) {
        std::copy_n(&trial_pop[size_t(i) * D], D, &pop[size_t(i) * D]);
        fit[i] = trial_fit[i];
        F[i] = trial_F[i];
        CR[i] = trial_CR[i];
        from_case[i] = trial_from_case[i];
        if (fit[i] < best) {
          best = fit[i];
          best_i = i;
          improved = true;
        }
      }
    }
    stall = improved ? 0 : stall + 1;
    if (trace) {
      trace->best_descends_from_case += from_case[best_i];
      if (best < last_significant - 1e-6 * std::abs(last_significant)) {
        last_significant = best;
        trace->last_significant_improvement = g + 1;
      }
    }
    if (improved && s.record_history) rec.history.push_back({rec.evaluations, best});
    if (check && !check(g + 1, &pop[size_t(best_i) * D], best)) {
      rec.termination = Termination::StoppedByCheck;
      rec.message = "the caller's check";
      ++g;
      break;
    }
  }
  if (g == s.max_generations && best <= s.target) {
    rec.termination = Termination::TargetReached;
    rec.message = "objective at or below the target";
  }
  rec.iterations = g;
  if (trace) {
    trace->generations = g;
    trace->final_best_descends_from_case = from_case[best_i];
  }
  rec.best = best;
  rec.x.assign(&pop[size_t(best_i) * D], &pop[size_t(best_i) * D] + D);
  rec.seconds = seconds_since(t0);
  return rec;
}

}  // namespace cider::opt
