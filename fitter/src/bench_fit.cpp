#include "cider/fit/bench_fit.h"

#include <tbb/parallel_for.h>

#include <Eigen/Core>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <numeric>
#include <optional>
#include <random>

#include "cider/files.h"
#include "cider/isa.h"
#include "cider/fit/fast_math.h"
#include "cider/fit/samples_file.h"
#include "cider/rng.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic.h"
#include "cider/opt/lm.h"
#include "objective_f32.h"
#include "objective_kernels.h"
#include "peak_flops.h"

#if CIDER_HAVE_TINY_SOLVER
#include <ceres/tiny_solver.h>
#endif

namespace cider::fit {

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

// Seconds per element of `f` (each call processes n elements), timed over repeated calls for
// at least `seconds`.
template <class F>
double seconds_per_element(double seconds, size_t n, F&& f) {
  uint64_t calls = 0;
  auto t0 = Clock::now();
  double el = 0;
  while (el < seconds) {
    for (int r = 0; r < 100; ++r) f();
    calls += 100;
    el = seconds_since(t0);
  }
  return el / (double(calls) * double(n));
}

// The objective's evaluations/s in double (SLEEF's deterministic exp/log) and in float (fast_log2 /
// fast_exp2, one register of lanes), each against two bounds measured in the same run: the core's FMA peak,
// and the op-mix bound, the time the kernel's operations take at their measured throughput
// (exp and log at their array rate, the rest at the FMA rate): per sample
// K (exp + log + 7 FMA) + 12 FMA, + 22 FMA for the rotation into a fitted normal's frame.
void throughput(std::ostream& os, const FitBenchOptions& o) {
  char buf[320];
  const double sec = o.seconds_per_measure;
  const double peak64 = measure_peak_gflops(sec), peak32 = measure_peak_gflops_f32(sec);
  const size_t N = 4096;
  std::vector<double> xd(N), yd(N);
  std::vector<float> xf(N), yf(N);
  for (size_t i = 0; i < N; ++i) {
    xd[i] = 0.01 + 2.0 * double(i) / N;  // log's inputs: bases in (0, 2)
    xf[i] = float(xd[i]);
  }
  volatile double sink = 0;
  const double log64 = seconds_per_element(sec, N, [&] { kernels::log_array(N, xd.data(), yd.data()); sink = sink + yd[7]; });
  const double log32 = seconds_per_element(sec, N, [&] { fast_log2(N, xf.data(), yf.data()); sink = sink + yf[7]; });
  for (size_t i = 0; i < N; ++i) {
    xd[i] = -30.0 * double(i) / N;  // exp's inputs: n ln base <= 0
    xf[i] = float(xd[i] / std::numbers::ln2);
  }
  const double exp64 = seconds_per_element(sec, N, [&] { kernels::exp_array(N, xd.data(), yd.data()); sink = sink + yd[7]; });
  const double exp32 = seconds_per_element(sec, N, [&] { fast_exp2(N, xf.data(), yf.data()); sink = sink + yf[7]; });
  const double fma64 = 2.0 / (peak64 * 1e9), fma32 = 2.0 / (peak32 * 1e9);  // seconds per lane-FMA

  os << "\n## Objective evaluations, one core\n\n";
  os << "Measured in this run (ns per element; FMA: one lane of the widest vector):\n\n"
        "| operation | double | float |\n|---|---|---|\n";
  std::snprintf(buf, sizeof buf, "| FMA (peak %.1f / %.1f GFLOP/s) | %.4f | %.4f |\n", peak64, peak32, fma64 * 1e9, fma32 * 1e9);
  os << buf;
  std::snprintf(buf, sizeof buf, "| log (SLEEF) / log2 (fast_log2) | %.3f | %.3f |\n", log64 * 1e9, log32 * 1e9);
  os << buf;
  std::snprintf(buf, sizeof buf, "| exp (SLEEF) / exp2 (fast_exp2) | %.3f | %.3f |\n\n", exp64 * 1e9, exp32 * 1e9);
  os << buf;
  os << "| kernel | lobes | normal | samples | evaluations/s | ns/sample | x double | fraction of FMA peak | fraction of op-mix bound |\n"
        "|---|---|---|---|---|---|---|---|---|\n";
  const std::string double_kernel = "double (SLEEF)",
                    float_kernel = "float (" + std::to_string(kernels::float_lanes()) + " lanes)";
  Params truth = ceramic_truth(0.5);
  for (bool normals : {false, true})
    for (int K : {1, 2})
      for (size_t n : {64, 256, 1024}) {
        TexelData t = texel_with(n, truth);
        ModelSpec m{.lobes = K, .normals = normals};
        Objective obj(t, m);
        std::vector<double> x(m.dim());
        Params p = truth;
        p.lobe_count = K;
        pack(m, p, x.data());
        double eps_double = 0;
        for (bool single : {false, true}) {
          const double eps = 1.0 / seconds_per_element(sec, 1, [&] {
            x[3] += 1e-12;  // defeat any caching of an unchanged point
            sink = sink + (single ? obj.value_f32(x.data()) : obj.value(x.data()));
          });
          if (!single) eps_double = eps;
          const double gf = eps * n * flops_per_sample(K) * 1e-9;
          const double fma = single ? fma32 : fma64;
          const double bound = K * ((single ? log32 + exp32 : log64 + exp64) + 7 * fma) + 12 * fma + (normals ? 22 * fma : 0);
          std::snprintf(buf, sizeof buf, "| %s | %d | %s | %zu | %.0f | %.2f | %.2f | %.3f | %.2f |\n",
                        (single ? float_kernel : double_kernel).c_str(), K, normals ? "yes" : "no", n, eps,
                        1e9 / (eps * n), eps / eps_double, gf / (single ? peak32 : peak64), bound * eps * n);
          os << buf;
        }
      }
  os << "\n(fraction of FMA peak counts 47 FLOPs per lobe per sample + 12, exp and log as 20 each, against the "
        "peak of the kernel's precision; see docs/performance.md)\n";

  // The same kernels at every level this build has and this CPU runs (cider/isa.h), side by side.
  const Isa chosen = kernel_isa();
  os << "\n## Kernel levels, one core (2 lobes, 256 samples, given normal)\n\n"
        "The kernels above ran at " << to_string(chosen) << ".\n\n"
        "| kernel level | double evaluations/s | float evaluations/s | double x lowest | float x lowest |\n|---|---|---|---|---|\n";
  TexelData t = texel_with(256, truth);
  ModelSpec m{.lobes = 2};
  Objective obj(t, m);
  std::vector<double> x(m.dim());
  pack(m, truth, x.data());
  double lowest[2] = {0, 0};
  for (Isa isa : runnable_isas()) {
    set_kernel_isa(isa);
    double eps[2];
    for (int single : {0, 1})
      eps[single] = 1.0 / seconds_per_element(sec, 1, [&] {
        x[3] += 1e-12;
        sink = sink + (single ? obj.value_f32(x.data()) : obj.value(x.data()));
      });
    if (lowest[0] == 0) std::copy(eps, eps + 2, lowest);
    std::snprintf(buf, sizeof buf, "| %s | %.0f | %.0f | %.2f | %.2f |\n", to_string(isa), eps[0], eps[1],
                  eps[0] / lowest[0], eps[1] / lowest[1]);
    os << buf;
  }
  set_kernel_isa(chosen);
}

// The probe: every residual-only evaluation (a trial point) with its time since the fit
// began, to find afterwards when a fit first came within 1e-4 of the best.
struct LmProbe {
  Clock::time_point start;
  std::vector<std::pair<double, double>> trials;  // (seconds, objective)
  void see(const double* r, int m_) {
    double e = 0;
    for (int i = 0; i < m_; ++i) e += r[i] * r[i];
    trials.push_back({seconds_since(start), e});
  }
};

// One solver's fits from every start of a case.
struct LmRow {
  std::string name;
  std::vector<double> times, its, best;
  std::vector<std::vector<std::pair<double, double>>> trials;
};

#if CIDER_HAVE_TINY_SOLVER
// Ceres' TinySolver from x0 (unbounded; tolerances matched to ours): its iterations and the
// objective at its result, +inf when that lies outside the box.
std::pair<double, double> tiny_solver_fit(const Objective& obj, const opt::BoxBounds& box, const std::vector<double>& x0, int M,
                                          LmProbe& probe, const std::function<void()>& begin) {
  struct Functor {
    typedef double Scalar;
    enum { NUM_RESIDUALS = Eigen::Dynamic, NUM_PARAMETERS = 11 };
    const Objective* obj;
    LmProbe* probe;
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
  return {double(summary.iterations), inside ? obj.value(x.data()) : INFINITY};
}
#endif

// The case's table rows: per solver, the median time and iterations, how many fits reached
// the best any solver found, and the median time to within 1e-4 of the start's best.
void lm_rows_table(std::ostream& os, const std::vector<LmRow>& rows, double spread, int fits, double e_best) {
  char buf[320];
  for (const LmRow& r : rows)
    for (double b : r.best) e_best = std::min(e_best, b);
  for (const LmRow& r : rows) {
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
      for (const LmRow& other : rows)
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

// One LM comparison: 200 starts at +-spread around the truth; a fit counts as converged when
// it is within 1e-4 (relative) of the best objective any solver found from any start (the
// problem is ill-conditioned: C and n of the sharp lobe trade off, so solvers stop at
// MINPACK-default tolerances well before 1e-6). Solvers stop by different rules, so besides
// the time to stop each row reports the time until the solver first evaluated a point within
// 1e-4 of the lowest objective any solver reached from the same start (every solver's trial
// points pass through the same probe).
void lm_case(std::ostream& os, const char* title, const std::vector<std::array<double, 6>>& dirs) {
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
  LmProbe probe;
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
    std::vector<LmRow> rows(4);
    rows[0].name = "ours (projected LM, normal equations)";
    rows[3].name = "ours, stopping at TinySolver's function tolerance (1e-6)";
    rows[1].name = "Eigen LevenbergMarquardt (MINPACK), bounds by sin transform";
    rows[2].name = "Ceres TinySolver (unbounded; tolerances matched to ours)";
    auto record = [&](LmRow& row, double iterations, double best) {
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
      const auto [iterations, best] = tiny_solver_fit(obj, box, x0, M, probe, begin);
      record(rows[2], iterations, best);
#endif
    }
    lm_rows_table(os, rows, spread, fits, e_best);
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
  auto time_us = [&](auto&& fn) { return seconds_per_element(seconds, 1, fn) * 1e6; };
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

// One texel fitted by jDE and by CIDER from the same seed, with their injection traces.
struct CaseRow {
  bool fitted = false;
  opt::RunRecord jde, cider;
  opt::InjectionTrace trace, jde_trace;
};

// Every texel of the benchmark's texels fitted both ways, tile by tile (each tile its own
// case base, as fit_texels).
std::vector<CaseRow> jde_and_cider(const std::vector<TexelData>& texels, const FitSettings& cs) {
  std::vector<CaseRow> rows(texels.size());
  const size_t T = size_t(cs.tile_texels), tiles = (texels.size() + T - 1) / T;
  tbb::parallel_for(size_t(0), tiles, [&](size_t tile) {
    opt::CaseBase base(size_t(cs.case_capacity));
    for (size_t i = tile * T; i < std::min(texels.size(), (tile + 1) * T); ++i) {
      const TexelData& t = texels[i];
      if (int(t.size()) < cs.min_samples) continue;
      Objective obj(t, cs.model);
      opt::BoxBounds box;
      cs.bounds.lower_upper(cs.model, box.lo, box.hi);
      auto f = [&](const double* x) { return obj.value_f32(x); };
      const uint64_t seed = hash_ids({cs.seed, t.id});
      std::vector<double> desc(3);
      t.mean_rgb(desc.data());
      std::vector<std::vector<double>> injected;
      for (const opt::Case* c : base.nearest(desc, size_t(cs.case_inject))) injected.push_back(c->solution);
      CaseRow& r = rows[i];
      r.fitted = true;
      r.jde = opt::jde(f, box, cs.jde, seed, {}, &r.jde_trace);
      r.cider = opt::jde(f, box, cs.jde, seed, injected, &r.trace);
      base.store(desc, r.cider.x, r.cider.best);
    }
  });
  return rows;
}

// The benchmark's texels: the samples file's, or the synthetic surface; `source` names them.
std::vector<TexelData> bench_texels(const FitBenchOptions& o, std::string& source) {
  std::vector<TexelData> texels;
  if (o.samples.empty()) {
    source = "the synthetic surface (" + std::to_string(o.grid) + " x " + std::to_string(o.grid) + ", 1% noise)";
    return synthetic_surface(o.grid, o.grid, 2, 0.01).texels;
  }
  const SamplesFile f = read_samples(o.samples);
  for (size_t i = 0; i < f.texels.size(); ++i) texels.push_back(f.texel(i));
  source = o.samples;
  return texels;
}

// CIDER against jDE, texel by texel in tile order (each tile its own case base, as fit_texels):
// the injected cases' objective on the texel against the random individuals', how often the
// best descends from a case, when the last significant improvement came, and the evaluations
// each needs to come within 1e-6 (relative) of jDE's final objective. DE only (no polish).
void cider_cases(std::ostream& os, const FitBenchOptions& o) {
  std::string source;
  const std::vector<TexelData> texels = bench_texels(o, source);
  FitSettings cs = preset("fast", Method::CIDER);
  cs.model.normals = o.normals;
  cs.model.peak_bound = true;
  auto t0 = Clock::now();
  const std::vector<CaseRow> rows = jde_and_cider(texels, cs);
  const double wall = seconds_since(t0);
  auto reach = [](const opt::RunRecord& r, double target) -> std::optional<uint64_t> {
    for (const auto& [e, v] : r.history)
      if (v <= target) return e;
    return std::nullopt;
  };
  size_t fitted = 0, with_cases = 0, case_beats_random_best = 0, case_beats_random_median = 0, final_from_case = 0,
         reached = 0;
  double sum_from_case_share = 0, sum_jde_reach = 0, sum_cider_reach = 0, sum_jde_evals = 0, sum_cider_evals = 0;
  std::vector<double> case_over_median, sig_j, sig_c, stop_j, stop_c;
  for (const CaseRow& r : rows) {
    if (!r.fitted) continue;
    ++fitted;
    sum_jde_evals += double(r.jde.evaluations);
    sum_cider_evals += double(r.cider.evaluations);
    sig_j.push_back(r.jde_trace.last_significant_improvement);
    stop_j.push_back(r.jde_trace.generations);
    sig_c.push_back(r.trace.last_significant_improvement);
    stop_c.push_back(r.trace.generations);
    const double target = r.jde.best + 1e-6 * std::abs(r.jde.best);
    auto ej = reach(r.jde, target), ec = reach(r.cider, target);
    if (ej && ec) {
      ++reached;
      sum_jde_reach += double(*ej);
      sum_cider_reach += double(*ec);
    }
    if (r.trace.injected_objective.empty()) continue;
    ++with_cases;
    const double best_case = *std::min_element(r.trace.injected_objective.begin(), r.trace.injected_objective.end());
    const double best_random = *std::min_element(r.trace.random_objective.begin(), r.trace.random_objective.end());
    const double med_random = median(r.trace.random_objective);
    case_beats_random_best += best_case < best_random;
    case_beats_random_median += best_case < med_random;
    case_over_median.push_back(best_case / med_random);
    final_from_case += r.trace.final_best_descends_from_case;
    sum_from_case_share += double(r.trace.best_descends_from_case) / std::max(1, r.trace.generations);
  }
  char buf[400];
  os << "\n## CIDER's case base against jDE (fast preset" << (o.normals ? " + normals" : "") << ", DE only) on " << source
     << "\n\n";
  std::snprintf(buf, sizeof buf,
                "%zu texels fitted by both in %.1f s (wall); %zu of them with cases injected (the first texel of each "
                "tile has none)\n\n",
                fitted, wall, with_cases);
  os << buf;
  os << "| measure | value |\n|---|---|\n";
  auto row = [&](const char* what, const std::string& v) { os << "| " << what << " | " << v << " |\n"; };
  auto pct = [](double a, double b) {
    char t[64];
    std::snprintf(t, sizeof t, "%.1f%% (%.0f of %.0f)", b > 0 ? 100 * a / b : 0.0, a, b);
    return std::string(t);
  };
  auto fmt = [](const char* f, double v) {
    char t[64];
    std::snprintf(t, sizeof t, f, v);
    return std::string(t);
  };
  row("best injected case below the random individuals' best (at initialisation)", pct(case_beats_random_best, with_cases));
  row("best injected case below the random individuals' median", pct(case_beats_random_median, with_cases));
  row("best injected case / random median objective (median over texels)", fmt("%.3g", median(case_over_median)));
  row("final best descends from a case (base-vector lineage)", pct(final_from_case, with_cases));
  row("share of generations whose best descends from a case (mean)", fmt("%.2f", sum_from_case_share / std::max<size_t>(1, with_cases)));
  row("jDE: generation of the last >1e-6 improvement / at stop (medians)", fmt("%.0f", median(sig_j)) + " / " + fmt("%.0f", median(stop_j)));
  row("CIDER: generation of the last >1e-6 improvement / at stop (medians)", fmt("%.0f", median(sig_c)) + " / " + fmt("%.0f", median(stop_c)));
  row("evaluations per texel, jDE / CIDER (mean)", fmt("%.0f", sum_jde_evals / fitted) + " / " + fmt("%.0f", sum_cider_evals / fitted));
  row("texels where CIDER comes within 1e-6 of jDE's final objective", pct(reached, fitted));
  row("evaluations to get there, CIDER / jDE (sums over those texels)", fmt("%.3f", sum_cider_reach / std::max(1.0, sum_jde_reach)));
}

}  // namespace

void bench_fit(std::ostream& os, const FitBenchOptions& o) {
  os << "# cider bench fit (kernels " << to_string(kernel_isa()) << ")\n";
  if (o.throughput) throughput(os, o);
  if (o.lm_peer) lm_peer(os, o);
  if (o.surface) surface(os, o);
  if (o.cider) cider_cases(os, o);
}

}  // namespace cider::fit
