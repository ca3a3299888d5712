#include "cider/fit/bench_fit.h"

#include <tbb/parallel_for.h>

#include <Eigen/Core>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <random>

#include "cider/files.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic.h"
#include "cider/opt/lm.h"

#if CIDER_HAVE_TINY_SOLVER
#include <ceres/tiny_solver.h>
#endif

namespace cider::fit {
double measure_peak_gflops(double seconds);

namespace {
using Clock = std::chrono::steady_clock;

double median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

// A texel with exactly n samples: rig-like directions, cycled with small perturbations.
TexelData texel_with(size_t n, const Params& truth) {
  auto dirs = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  std::vector<std::array<double, 6>> d;
  std::mt19937_64 g(4);
  std::normal_distribution<double> N(0, 0.01);
  for (size_t j = 0; j < n; ++j) {
    auto a = dirs[j % dirs.size()];
    if (j >= dirs.size())
      for (int c = 0; c < 6; ++c) a[c] += N(g);
    for (int o : {0, 3}) {
      double l = std::sqrt(a[o] * a[o] + a[o + 1] * a[o + 1] + a[o + 2] * a[o + 2]);
      for (int c = 0; c < 3; ++c) a[o + c] /= l;
    }
    d.push_back(a);
  }
  return synthesize(truth, d, 0.01, 5);
}

// Arithmetic per sample of the objective, counting exp and log as 20 flops each (their
// polynomial evaluation): per lobe base 5, n ln base 1, exp + log 40, sum 1; residuals 12.
double flops_per_sample(int lobes) { return 47.0 * lobes + 12.0; }

void throughput(std::ostream& os, const FitBenchOptions& o) {
  char buf[256];
  double peak = measure_peak_gflops(o.seconds_per_measure);
  os << "\n## Objective evaluations, one core\n\n";
  std::snprintf(buf, sizeof buf, "measured FMA peak of this core: %.1f GFLOP/s (double)\n\n", peak);
  os << buf;
  os << "| lobes | normal | samples | evaluations/s | ns/sample | GFLOP/s | fraction of peak |\n|---|---|---|---|---|---|---|\n";
  Params truth = ceramic_truth(0.5);
  for (bool normals : {false, true})
  for (int K : {1, 2})
    for (size_t n : {64, 256, 1024}) {
      TexelData t = texel_with(n, truth);
      ModelSpec m{.lobes = K, .normals = normals};
      Objective obj(t, m);
      std::vector<double> x(m.dim());
      Params p = truth;
      p.lobes = K;
      pack(m, p, x.data());
      volatile double sink = 0;
      uint64_t evals = 0;
      auto t0 = Clock::now();
      double el = 0;
      while (el < o.seconds_per_measure) {
        for (int r = 0; r < 200; ++r) {
          x[3] += 1e-12;  // defeat any caching of an unchanged point
          sink = sink + obj.value(x.data());
        }
        evals += 200;
        el = seconds_since(t0);
      }
      double eps = evals / el, gf = eps * n * flops_per_sample(K) * 1e-9;
      // GFLOP/s counts the lobe arithmetic only (the rotation into the fitted frame adds 36
      // FLOPs per sample, not counted).
      std::snprintf(buf, sizeof buf, "| %d | %s | %zu | %.0f | %.2f | %.2f | %.3f |\n", K, normals ? "yes" : "no", n, eps,
                    1e9 / (eps * n), gf, gf / peak);
      os << buf;
    }
  os << "\n(FLOPs counted " << "as 47 per lobe per sample + 12, exp and log as 20 each; see docs/performance.md)\n";
}

// One LM comparison: 200 starts at +-spread around the truth; a fit counts as converged when
// it is within 1e-4 (relative) of the best objective any solver found from any start (the
// problem is ill-conditioned: C and n of the sharp lobe trade off, so solvers stop at
// MINPACK-default tolerances well before 1e-6). Solvers stop by different rules, so besides
// the time to stop each row reports the time until the solver first evaluated a point within
// 1e-4 of the lowest objective any solver reached from the same start (every solver's trial
// points pass through the same probe).
void lm_case(std::ostream& os, const char* title, const std::vector<std::array<double, 6>>& dirs) {
  char buf[320];
  os << "\n" << title << "\n\n";
  os << "| start | solver | median time to stop (us) | median iterations | converged | median time to within 1e-4 of the start's best (us) |\n"
        "|---|---|---|---|---|---|\n";
  Params truth = ceramic_truth(0.5);
  TexelData t = synthesize(truth, dirs, 0.01, 5);
  ModelSpec m{.lobes = 2};
  Objective obj(t, m);
  std::vector<double> xt(m.dim());
  pack(m, truth, xt.data());
  opt::BoxBounds box;
  Bounds{}.lower_upper(m, box.lo, box.hi);
  const int M = 3 * int(t.size());
  auto plain = [&](const double* x, double* r_, double* J) { obj.residuals(x, r_, J); };
  double e_best = opt::levenberg_marquardt(plain, M, box, xt, {.max_iterations = 20000, .ftol = 0, .xtol = 0}).best;
  // The probe: every residual-only evaluation (a trial point) with its time since the fit
  // began, to find afterwards when a fit first came within 1e-4 of the best.
  struct Probe {
    Clock::time_point start;
    std::vector<std::pair<double, double>> trials;  // (seconds, objective)
    void see(const double* r, int m_) {
      double e = 0;
      for (int i = 0; i < m_; ++i) e += r[i] * r[i];
      trials.push_back({seconds_since(start), e});
    }
  } probe;
  auto res = [&](const double* x, double* r_, double* J) {
    obj.residuals(x, r_, J);
    if (!J) probe.see(r_, M);
  };
  for (double spread : {0.01, 0.05, 0.10}) {
    std::mt19937_64 g(11);
    std::uniform_real_distribution<double> U(-spread, spread);
    const int fits = 200;
    std::vector<std::vector<double>> starts;
    for (int i = 0; i < fits; ++i) {
      std::vector<double> x = xt;
      for (double& v : x) v *= 1 + U(g);
      for (int j = 0; j < m.dim(); ++j) x[j] = std::clamp(x[j], box.lo[j], box.hi[j]);
      starts.push_back(x);
    }
    struct Row {
      std::string name;
      std::vector<double> times, its, best;
      std::vector<std::vector<std::pair<double, double>>> trials;
    };
    std::vector<Row> rows(4);
    rows[0].name = "ours (projected LM, normal equations)";
    rows[3].name = "ours, stopping at TinySolver's function tolerance (1e-6)";
    rows[1].name = "Eigen LevenbergMarquardt (MINPACK), bounds by sin transform";
    rows[2].name = "Ceres TinySolver (unbounded; tolerances matched to ours)";
    auto record = [&](Row& row, double iterations, double best) {
      row.times.push_back(seconds_since(probe.start));
      row.its.push_back(iterations);
      row.best.push_back(best);
      row.trials.push_back(std::move(probe.trials));
    };
    auto begin = [&] {
      probe.trials.clear();
      probe.start = Clock::now();
    };
    for (const auto& x0 : starts) {
      begin();
      opt::RunRecord a = opt::levenberg_marquardt(res, M, box, x0, {});
      record(rows[0], a.iterations, a.best);
      begin();
      opt::RunRecord a6 = opt::levenberg_marquardt(res, M, box, x0, {.ftol = 1e-6, .xtol = 1e-8});
      record(rows[3], a6.iterations, a6.best);
      begin();
      opt::RunRecord b = opt::levenberg_marquardt_eigen(res, M, box, x0, {});
      record(rows[1], b.iterations, b.best);
#if CIDER_HAVE_TINY_SOLVER
      struct Functor {
        typedef double Scalar;
        enum { NUM_RESIDUALS = Eigen::Dynamic, NUM_PARAMETERS = 11 };
        const Objective* obj;
        Probe* probe;
        int m;
        int NumResiduals() const { return m; }
        bool operator()(const double* x, double* r, double* J) const {
          obj->residuals(x, r, J);  // column-major, as TinySolver wants it
          if (!J) probe->see(r, m);
          return true;
        }
      };
      Functor f{&obj, &probe, M};
      Eigen::Matrix<double, 11, 1> x;
      for (int j = 0; j < 11; ++j) x[j] = x0[j];
      ceres::TinySolver<Functor> solver;
      solver.options.max_num_iterations = 2000;
      // TinySolver's function tolerance is an absolute change of cost (= E/2); match our
      // relative 1.49e-8 at the start's cost, and our step tolerance.
      {
        std::vector<double> r0(M);
        obj.residuals(x0.data(), r0.data());
        double cost0 = 0;
        for (double v : r0) cost0 += 0.5 * v * v;
        solver.options.function_tolerance = 1.49e-8 * cost0;
        solver.options.parameter_tolerance = 1.49e-8;
      }
      begin();
      auto summary = solver.Solve(f, &x);
      // Unbounded: a result outside the box is not a solution of the bounded problem.
      bool inside = true;
      for (int j = 0; j < 11; ++j) inside = inside && x[j] >= box.lo[j] && x[j] <= box.hi[j];
      record(rows[2], summary.iterations, inside ? obj.value(x.data()) : INFINITY);
#endif
    }
    for (const Row& r : rows)
      for (double b : r.best) e_best = std::min(e_best, b);
    for (const Row& r : rows) {
      if (r.times.empty()) {
        os << "| | " << r.name << " | not built (libceres-dev missing) | | | |\n";
        continue;
      }
      int ok = 0;
      for (double b : r.best) ok += b <= e_best * (1 + 1e-4);
      // Per start: the first trial within 1e-4 of the lowest objective any solver reached
      // from that start (local convergence speed; the global best is in another basin from
      // most starts of the first case).
      std::vector<double> to_target;
      for (size_t f = 0; f < r.trials.size(); ++f) {
        double e_start = INFINITY;
        for (const Row& other : rows)
          if (f < other.best.size()) e_start = std::min(e_start, other.best[f]);
        double when = INFINITY;
        for (const auto& [sec, e] : r.trials[f])
          if (e <= e_start * (1 + 1e-4)) {
            when = sec;
            break;
          }
        to_target.push_back(when);
      }
      double tt = median(to_target);
      char ttbuf[64];
      if (std::isfinite(tt))
        std::snprintf(ttbuf, sizeof ttbuf, "%.0f", tt * 1e6);
      else
        std::snprintf(ttbuf, sizeof ttbuf, "not reached in most fits");
      std::snprintf(buf, sizeof buf, "| +-%.0f%% | %s | %.0f | %.0f | %d/%d | %s |\n", spread * 100, r.name.c_str(),
                    median(r.times) * 1e6, median(r.its), ok, fits, ttbuf);
      os << buf;
    }
  }
}

// The parts of one LM iteration at the peer comparison's shape, each timed over repeated
// calls (the normal equations both ways side by side: ours by column dot products, Eigen's
// general products).
void lm_iteration_parts(std::ostream& os, const std::vector<std::array<double, 6>>& dirs, double seconds) {
  Params truth = ceramic_truth(0.5);
  TexelData t = synthesize(truth, dirs, 0.01, 5);
  ModelSpec m{.lobes = 2};
  Objective obj(t, m);
  const int M = 3 * int(t.size()), D = m.dim();
  std::vector<double> x(D), r(M);
  pack(m, truth, x.data());
  Eigen::MatrixXd J(M, D), H(D, D);
  Eigen::VectorXd rv(M), g(D);
  volatile double sink = 0;
  auto time_us = [&](auto&& fn) {
    uint64_t calls = 0;
    auto t0 = Clock::now();
    double el = 0;
    while (el < seconds) {
      for (int k = 0; k < 100; ++k) fn();
      calls += 100;
      el = seconds_since(t0);
    }
    return el / double(calls) * 1e6;
  };
  char buf[200];
  os << "\nThe parts of an iteration (us per call):\n\n| part | us |\n|---|---|\n";
  auto row = [&](const char* name, double us) {
    std::snprintf(buf, sizeof buf, "| %s | %.2f |\n", name, us);
    os << buf;
  };
  row("residuals", time_us([&] {
        x[3] += 1e-13;
        obj.residuals(x.data(), r.data());
        sink = sink + r[0];
      }));
  row("residuals and Jacobian (column-major)", time_us([&] {
        x[3] += 1e-13;
        obj.residuals(x.data(), r.data(), J.data());
        sink = sink + J(0, 3);
      }));
  for (int i = 0; i < M; ++i) rv[i] = r[i];
  row("J^T J and J^T r by column dot products (ours: opt::normal_equations)", time_us([&] {
        opt::normal_equations(J, rv, H, g);
        sink = sink + H(1, 0);
      }));
  row("J^T J and J^T r by Eigen's matrix products", time_us([&] {
        H.noalias() = J.transpose() * J;
        g.noalias() = J.transpose() * rv;
        sink = sink + H(1, 0);
      }));
}

void lm_peer(std::ostream& os, const FitBenchOptions& o) {
  os << "\n## LM time per fit: 11 parameters (2 lobes), 300 residuals (100 samples, 1% noise), analytic Jacobian, one core\n";
  auto all = rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54});
  std::vector<std::array<double, 6>> spread, first;
  for (size_t j = 0; j < 100; ++j) spread.push_back(all[j * all.size() / 100]);
  first.assign(all.begin(), all.begin() + 100);
  lm_iteration_parts(os, spread, o.seconds_per_measure);
  lm_case(os, "Samples spread over the texel's directions (the optimum lies inside the bounds):", spread);
  lm_case(os, "The texel's first 100 directions (the sharp lobe is weakly observed; the bounded optimum has C on its bound):", first);
}

void surface(std::ostream& os, const FitBenchOptions& o) {
  char buf[512];
  auto t_gen = Clock::now();
  SyntheticSurface s = synthetic_surface(o.grid, o.grid, 2, 0.0, 1);
  std::snprintf(buf, sizeof buf, "\n## Surface: %d x %d synthetic texels (2-lobe glaze, noise-free, rig-like directions; %.2f s to make)\n\n",
                o.grid, o.grid, seconds_since(t_gen));
  os << buf;
  os << "| method:preset | model | wall (s) | median time/texel (ms) | median evaluations/texel | median BRDF rel. error | texels < 1e-3 | median rms |\n"
        "|---|---|---|---|---|---|---|---|\n";
  std::vector<TexelFit> jde_paper, cider_paper;
  for (const std::string& run : o.runs) {
    const MethodChoice choice = parse_method_choice(run, "--runs");
    if (choice.preset.empty()) throw Error("--runs", "\"" + run + "\": expected method:preset[+normals]");
    FitSettings fs = preset(choice.preset, choice.method);
    fs.model.normals = choice.normals;  // the surface's normals are exact: this measures the cost
    auto t0 = Clock::now();
    std::vector<TexelFit> fits = fit_texels(s.texels, fs);
    double wall = seconds_since(t0);
    std::vector<double> times, evals, errs, rms;
    int good = 0;
    for (size_t i = 0; i < fits.size(); ++i) {
      times.push_back(fits[i].run.seconds);
      evals.push_back(double(fits[i].run.evaluations));
      double e = brdf_error(fits[i].params, s.truth[i]).relative;
      errs.push_back(e);
      rms.push_back(fits[i].rms);
      good += e < 1e-3;
    }
    std::snprintf(buf, sizeof buf, "| %s | %s | %.1f | %.1f | %.0f | %.2e | %d/%zu | %.2e |\n", run.c_str(),
                  fs.model.describe().c_str(), wall, median(times) * 1e3, median(evals), median(errs), good, fits.size(),
                  median(rms));
    os << buf;
    os.flush();
    if (run == "jde:paper-ceramic") jde_paper = fits;
    if (run == "cider:paper-ceramic") cider_paper = fits;
  }
  if (!jde_paper.empty() && !cider_paper.empty()) {
    // For each texel, the evaluations CIDER needed to reach jDE's final objective, over the
    // evaluations jDE used in all.
    std::vector<double> ratio;
    int reached = 0;
    for (size_t i = 0; i < jde_paper.size(); ++i) {
      double target = jde_paper[i].objective * (1 + 1e-9) + 1e-30;
      for (const auto& [ev, best] : cider_paper[i].run.history)
        if (best <= target) {
          ratio.push_back(double(ev) / double(jde_paper[i].run.evaluations));
          ++reached;
          break;
        }
    }
    std::snprintf(buf, sizeof buf,
                  "\nCIDER (paper preset) reached jDE's final objective on %d of %zu texels; median evaluations to "
                  "get there / jDE's evaluations: **%.3f** (the paper's wall-time ratio: 0.81)\n",
                  reached, jde_paper.size(), median(ratio));
    os << buf;
  }
}

}  // namespace

void bench_fit(std::ostream& os, const FitBenchOptions& o) {
  os << "# cider bench fit\n";
  if (o.throughput) throughput(os, o);
  if (o.lm_peer) lm_peer(os, o);
  if (o.surface) surface(os, o);
}

}  // namespace cider::fit
