#pragma once
// `cider bench fit`: objective throughput against the core's measured peak, LM time per fit
// against Ceres' TinySolver (when built with it), and LM / jDE / CIDER on a synthetic
// surface: time, evaluations and BRDF error per texel, and CIDER's evaluations to reach
// jDE's final objective.
#include <ostream>
#include <string>
#include <vector>

namespace cider::fit {

struct FitBenchOptions {
  int grid = 32;                  // grid x grid texels for the surface part
  std::vector<std::string> runs = {"lm:paper-ceramic", "jde:paper-ceramic", "cider:paper-ceramic",
                                   "jde:fast", "cider:fast"};
  bool throughput = true, lm_peer = true, surface = true;
  double seconds_per_measure = 0.3;
};

void bench_fit(std::ostream& os, const FitBenchOptions& o);

}  // namespace cider::fit
