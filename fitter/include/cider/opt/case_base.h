#pragma once
// The case base of CIDER (paper, section 4.1): cases are (problem descriptor, solution);
// similarity is Euclidean distance between descriptors (for reflectance: the texel's mean
// observed RGB). Retrieval returns the k most similar cases; storing into a full base first
// removes the stored case most similar to the new one (so the base keeps diverse cases).
// Ties are broken by insertion order, so the base is deterministic.
#include <cstddef>
#include <cstdint>
#include <vector>

namespace cider::opt {

struct Case {
  std::vector<double> descriptor;
  std::vector<double> solution;
  double objective = 0;
  uint64_t order = 0;  // insertion counter
};

class CaseBase {
 public:
  explicit CaseBase(size_t capacity = 40) : capacity_(capacity) {}
  size_t size() const { return cases_.size(); }
  size_t capacity() const { return capacity_; }
  const std::vector<Case>& cases() const { return cases_; }

  // The k most similar cases, most similar first.
  std::vector<const Case*> nearest(const std::vector<double>& descriptor, size_t k) const;
  void store(std::vector<double> descriptor, std::vector<double> solution, double objective);

 private:
  size_t capacity_;
  std::vector<Case> cases_;
  uint64_t counter_ = 0;
};

}  // namespace cider::opt
