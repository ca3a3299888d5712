#pragma once
// `cider bench fit`: objective throughput against the core's measured peak and op-mix bound,
// LM time per fit against Ceres' TinySolver (when built with it), LM / jDE / CIDER on a
// synthetic surface: time, evaluations and BRDF error per texel, and CIDER's evaluations to
// reach jDE's final objective; and (part `cider`) what CIDER's injected cases do.
#include <ostream>
#include <string>
#include <vector>

namespace cider::fit {

struct FitBenchOptions {
  int grid = 32;                  // grid x grid texels for the surface part
  std::vector<std::string> runs = {"lm:paper-ceramic", "jde:paper-ceramic", "cider:paper-ceramic",
                                   "jde:fast", "cider:fast"};
  bool throughput = true, lm_peer = true, surface = true;
  // What CIDER's case base does against jDE (the fast preset's DE, float objective, peak
  // bound as `cider run`), on `samples` (a samples file; empty: the synthetic surface).
  bool cider = false;
  std::string samples;
  bool normals = false;
  double seconds_per_measure = 0.3;
};

void bench_fit(std::ostream& os, const FitBenchOptions& o);

}  // namespace cider::fit
