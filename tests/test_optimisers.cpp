// The generic optimisers: jDE on standard functions, its rules and determinism; the case
// base; CIDER given the exact solution; LM on a known least-squares problem.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include "cider/error.h"
#include "cider/opt/case_base.h"
#include "cider/opt/jde.h"
#include "cider/opt/lm.h"

using namespace cider;
using namespace cider::opt;

namespace {
BoxBounds box(int d, double lo, double hi) { return {std::vector<double>(d, lo), std::vector<double>(d, hi)}; }
double sphere(const double* x, int d) {
  double s = 0;
  for (int i = 0; i < d; ++i) s += x[i] * x[i];
  return s;
}
double rosenbrock(const double* x, int d) {
  double s = 0;
  for (int i = 0; i + 1 < d; ++i) s += 100 * std::pow(x[i + 1] - x[i] * x[i], 2) + std::pow(1 - x[i], 2);
  return s;
}
double rastrigin(const double* x, int d) {
  double s = 10.0 * d;
  for (int i = 0; i < d; ++i) s += x[i] * x[i] - 10 * std::cos(2 * std::numbers::pi * x[i]);
  return s;
}
}  // namespace

TEST(Jde, SolvesSphere) {
  JdeSettings s{.population = 50, .max_generations = 1500, .stall_generations = 0};
  RunRecord r = jde([](const double* x) { return sphere(x, 10); }, box(10, -100, 100), s, 1);
  EXPECT_LT(r.best, 1e-20);
  EXPECT_EQ(r.termination, Termination::MaxIterations);
  EXPECT_EQ(r.evaluations, 50u * 1501);
}

TEST(Jde, SolvesRastriginAndMostRosenbrockRuns) {
  JdeSettings s{.population = 50, .max_generations = 3000, .stall_generations = 0};
  RunRecord r = jde([](const double* x) { return rastrigin(x, 10); }, box(10, -5.12, 5.12), s, 2);
  EXPECT_LT(r.best, 1e-10);  // the global minimum 0 (not a local one at >= 1)
  // Rosenbrock in 10-D has a local minimum near x0 = -1 where DE runs can settle: test the
  // fraction of runs that reach the global one.
  int converged = 0;
  for (uint64_t seed = 0; seed < 6; ++seed) {
    RunRecord q = jde([](const double* x) { return rosenbrock(x, 5); }, box(5, -2.048, 2.048), {.population = 40, .max_generations = 3000, .stall_generations = 0}, seed);
    converged += q.best < 1e-8;
  }
  EXPECT_GE(converged, 5);
}

TEST(Jde, IsDeterministicAndHonoursBoundsAndStopping) {
  auto f = [](const double* x) { return sphere(x, 4) + 1.0; };
  BoxBounds b = box(4, 0.5, 3.0);  // the optimum x = 0 lies outside: solutions on the bound
  b.lo[2] = b.hi[2] = 2.0;          // a degenerate bound fixes a parameter
  JdeSettings s{.population = 20, .max_generations = 500, .stall_generations = 30};
  RunRecord a = jde(f, b, s, 9), c = jde(f, b, s, 9), d = jde(f, b, s, 10);
  EXPECT_EQ(a.x, c.x);
  EXPECT_EQ(a.evaluations, c.evaluations);
  EXPECT_NE(a.x, d.x);
  EXPECT_EQ(a.termination, Termination::Stalled);
  EXPECT_LT(a.iterations, 500);
  EXPECT_TRUE(b.contains(a.x.data()));
  EXPECT_EQ(a.x[2], 2.0);
  EXPECT_NEAR(a.x[0], 0.5, 1e-9);
  EXPECT_NEAR(a.best, 1.0 + 3 * 0.25 + 4.0, 1e-9);
  // History is monotone and ends at the best.
  for (size_t i = 1; i < a.history.size(); ++i) EXPECT_LT(a.history[i].second, a.history[i - 1].second);
  EXPECT_EQ(a.history.back().second, a.best);
  // Target stop.
  JdeSettings t = s;
  t.target = 6.0;
  EXPECT_EQ(jde(f, b, t, 9).termination, Termination::TargetReached);
  // Bad settings are errors.
  EXPECT_THROW(jde(f, b, {.population = 3}, 1), Error);
  BoxBounds bad = box(2, 1, 0);
  EXPECT_THROW(jde(f, bad, s, 1), Error);
}

// The caller's per-generation check sees every generation's best in order and can stop the run;
// the injection trace follows the injected individuals.
TEST(Jde, GenerationCheckStopsTheRunAndTheTraceFollowsTheCases) {
  auto f = [](const double* x) { return sphere(x, 4); };
  JdeSettings s{.population = 20, .max_generations = 500, .stall_generations = 0};
  std::vector<int> seen;
  double last_best = INFINITY;
  bool monotone = true;
  GenerationCheck check = [&](int g, const double* x, double best) {
    seen.push_back(g);
    monotone = monotone && best <= last_best && best == sphere(x, 4);
    last_best = best;
    return g < 37;
  };
  RunRecord r = jde(f, box(4, -1, 1), s, 5, {}, nullptr, check);
  EXPECT_EQ(r.termination, Termination::StoppedByCheck);
  EXPECT_EQ(r.iterations, 37);
  EXPECT_EQ(r.evaluations, 20u * 38);  // the initial population and 37 generations
  ASSERT_EQ(seen.size(), 37u);
  for (int g = 0; g < 37; ++g) EXPECT_EQ(seen[size_t(g)], g + 1);
  EXPECT_TRUE(monotone);
  EXPECT_EQ(r.best, last_best);
  // A case at the optimum: the best descends from it in every generation.
  InjectionTrace trace;
  RunRecord c = jde(f, box(4, -1, 1), {.population = 20, .max_generations = 30, .stall_generations = 0}, 5,
                    {std::vector<double>(4, 0.0)}, &trace);
  EXPECT_EQ(trace.injected_objective, std::vector<double>{0.0});
  EXPECT_EQ(trace.random_objective.size(), 19u);
  EXPECT_EQ(trace.generations, 30);
  EXPECT_EQ(trace.best_descends_from_case, 30);
  EXPECT_TRUE(trace.final_best_descends_from_case);
  EXPECT_EQ(c.best, 0.0);
}

TEST(Cider, ExactCaseConvergesAtOnce) {
  // Injecting the exact solution: the initial population already holds the optimum.
  auto f = [](const double* x) { return rosenbrock(x, 6); };
  JdeSettings s{.population = 40, .max_generations = 2000, .stall_generations = 20, .target = 1e-30};
  RunRecord with = jde(f, box(6, -2, 2), s, 3, {std::vector<double>(6, 1.0)});
  EXPECT_EQ(with.best, 0.0);
  EXPECT_EQ(with.termination, Termination::TargetReached);
  EXPECT_EQ(with.evaluations, 40u);  // the initial population only
  RunRecord without = jde(f, box(6, -2, 2), s, 3);
  EXPECT_GT(without.evaluations, 100 * with.evaluations);
}

TEST(CaseBase, CapacityNearestAndReplacementOfTheMostSimilar) {
  CaseBase base(3);
  base.store({0.0, 0.0, 0.0}, {1}, 0);
  base.store({1.0, 0.0, 0.0}, {2}, 0);
  base.store({0.0, 5.0, 0.0}, {3}, 0);
  EXPECT_EQ(base.size(), 3u);
  auto near = base.nearest({0.9, 0.1, 0.0}, 2);
  ASSERT_EQ(near.size(), 2u);
  EXPECT_EQ(near[0]->solution[0], 2);
  EXPECT_EQ(near[1]->solution[0], 1);
  // Full: storing (0.2, 0, 0) removes the most similar stored case, (0, 0, 0).
  base.store({0.2, 0.0, 0.0}, {4}, 0);
  EXPECT_EQ(base.size(), 3u);
  std::vector<double> sols;
  for (const Case& c : base.cases()) sols.push_back(c.solution[0]);
  EXPECT_EQ(sols, (std::vector<double>{2, 3, 4}));
  // Ties: equal distances resolve by insertion order (deterministic).
  CaseBase tie(2);
  tie.store({1.0}, {10}, 0);
  tie.store({-1.0}, {11}, 0);
  EXPECT_EQ(tie.nearest({0.0}, 1)[0]->solution[0], 10);
  tie.store({0.0}, {12}, 0);  // both at distance 1: the older goes
  EXPECT_EQ(tie.cases()[0].solution[0], 11);
  EXPECT_TRUE(CaseBase(0).nearest({0.0}, 5).empty());
}

TEST(LevenbergMarquardt, FitsAnExponentialWithBounds) {
  // y = a exp(-b t) + c, known parameters; an analytic Jacobian.
  const double a = 2.5, b = 1.3, c = 0.4;
  std::vector<double> ts, ys;
  for (int i = 0; i < 40; ++i) {
    ts.push_back(0.1 * i);
    ys.push_back(a * std::exp(-b * 0.1 * i) + c);
  }
  Residuals f = [&](const double* x, double* r, double* J) {
    for (size_t i = 0; i < ts.size(); ++i) {
      double e = std::exp(-x[1] * ts[i]);
      r[i] = ys[i] - (x[0] * e + x[2]);
      if (J) {
        J[i] = -e;  // column-major
        J[40 + i] = x[0] * ts[i] * e;
        J[80 + i] = -1;
      }
    }
  };
  BoxBounds bb{{0, 0, 0}, {10, 10, 10}};
  RunRecord r = levenberg_marquardt(f, 40, bb, {1, 1, 1}, {});
  EXPECT_NEAR(r.x[0], a, 1e-8);
  EXPECT_NEAR(r.x[1], b, 1e-8);
  EXPECT_NEAR(r.x[2], c, 1e-8);
  EXPECT_LT(r.best, 1e-20);
  EXPECT_EQ(r.termination, Termination::Converged) << r.message;
  // A bound that excludes the truth: the fit stays inside and ends on the bound.
  BoxBounds tight{{0, 0, 0}, {10, 1.0, 10}};
  RunRecord q = levenberg_marquardt(f, 40, tight, {1, 0.5, 1}, {});
  EXPECT_TRUE(tight.contains(q.x.data()));
  EXPECT_NEAR(q.x[1], 1.0, 1e-3);
  // Singular Jacobian (a parameter that does not enter): no NaN, a clean stop.
  Residuals g = [&](const double* x, double* r, double* J) {
    f(x, r, J);
    if (J)
      for (size_t i = 0; i < ts.size(); ++i) J[80 + i] = 0;  // pretend c has no effect
  };
  RunRecord s = levenberg_marquardt(g, 40, bb, {1, 1, 1}, {.max_iterations = 50});
  for (double v : s.x) EXPECT_TRUE(std::isfinite(v));
  EXPECT_TRUE(std::isfinite(s.best));
  // Fewer residuals than parameters: reported, not a crash.
  Residuals two = [&](const double* x, double* r, double*) { r[0] = x[0] - 1; r[1] = x[1] - x[2]; };
  RunRecord u = levenberg_marquardt(two, 2, bb, {1, 1, 1}, {});
  EXPECT_EQ(u.termination, Termination::ImproperInput);
  EXPECT_NE(u.message.find("fewer residuals"), std::string::npos);
}

TEST(LevenbergMarquardt, BoxConstrainedLinearLeastSquaresMeetsTheKktConditions) {
  // min |A x - y|^2 over a box is convex with a unique optimum, characterised by the KKT
  // conditions: zero gradient on free parameters, gradient >= 0 on a lower bound and <= 0 on
  // an upper one. y is made from a point outside the box in several coordinates so that
  // bounds are active (steps cross them and get pinned).
  std::mt19937_64 g(3);
  std::normal_distribution<double> N(0, 1);
  for (int trial = 0; trial < 20; ++trial) {
    const int m = 30, d = 6;
    std::vector<double> A(size_t(m) * d), y(m);  // A column-major
    for (double& a : A) a = N(g);
    std::vector<double> outside(d);
    for (double& v : outside) v = 2.0 * N(g);
    for (int i = 0; i < m; ++i) {
      y[i] = 0.1 * N(g);
      for (int j = 0; j < d; ++j) y[i] += A[size_t(j) * m + i] * outside[j];
    }
    Residuals f = [&](const double* x, double* r, double* J) {
      for (int i = 0; i < m; ++i) {
        r[i] = -y[i];
        for (int j = 0; j < d; ++j) r[i] += A[size_t(j) * m + i] * x[j];
      }
      if (J) std::copy(A.begin(), A.end(), J);
    };
    BoxBounds bb = box(d, -1, 1);
    RunRecord rec = levenberg_marquardt(f, m, bb, std::vector<double>(d, 0.0), {});
    ASSERT_TRUE(bb.contains(rec.x.data()));
    std::vector<double> r(m);
    f(rec.x.data(), r.data(), nullptr);
    int active = 0;
    for (int j = 0; j < d; ++j) {
      double gj = 0;  // gradient of |r|^2 / 2
      for (int i = 0; i < m; ++i) gj += A[size_t(j) * m + i] * r[i];
      const bool at_lo = rec.x[j] <= -1 + 1e-12, at_hi = rec.x[j] >= 1 - 1e-12;
      active += at_lo || at_hi;
      if (at_lo)
        EXPECT_GT(gj, -1e-6) << "trial " << trial << " parameter " << j;
      else if (at_hi)
        EXPECT_LT(gj, 1e-6) << "trial " << trial << " parameter " << j;
      else
        EXPECT_NEAR(gj, 0.0, 1e-6) << "trial " << trial << " parameter " << j;
    }
    EXPECT_GT(active, 0) << "trial " << trial << ": the test needs active bounds";
    EXPECT_EQ(rec.termination, Termination::Converged) << rec.message;
  }
}
