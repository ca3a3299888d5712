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

struct RunRecord {
  std::vector<double> x;       // best point
  double best = 0;             // objective at x
  uint64_t evaluations = 0;    // objective evaluations (LM: residual + Jacobian evaluations)
  int iterations = 0;          // generations (DE) or iterations (LM)
  double seconds = 0;
  std::string stop_reason;
  // Best-so-far objective against evaluations, one point per improvement (anytime curve).
  std::vector<std::pair<uint64_t, double>> history;
};

}  // namespace cider::opt
