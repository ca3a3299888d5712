#include "cider/opt/case_base.h"

#include <algorithm>

namespace cider::opt {
namespace {
double distance2(const std::vector<double>& a, const std::vector<double>& b) {
  double d = 0;
  for (size_t i = 0; i < a.size() && i < b.size(); ++i) d += (a[i] - b[i]) * (a[i] - b[i]);
  return d;
}
}  // namespace

std::vector<const Case*> CaseBase::nearest(const std::vector<double>& descriptor, size_t k) const {
  std::vector<const Case*> out;
  for (const Case& c : cases_) out.push_back(&c);
  std::stable_sort(out.begin(), out.end(), [&](const Case* a, const Case* b) {
    double da = distance2(a->descriptor, descriptor), db = distance2(b->descriptor, descriptor);
    return da < db || (da == db && a->order < b->order);
  });
  if (out.size() > k) out.resize(k);
  return out;
}

void CaseBase::store(std::vector<double> descriptor, std::vector<double> solution, double objective) {
  if (capacity_ == 0) return;
  if (cases_.size() >= capacity_) {
    auto victim = cases_.begin();
    double best = distance2(victim->descriptor, descriptor);
    for (auto it = cases_.begin() + 1; it != cases_.end(); ++it) {
      double d = distance2(it->descriptor, descriptor);
      if (d < best) {  // strict: the oldest of equally similar cases goes first
        best = d;
        victim = it;
      }
    }
    cases_.erase(victim);
  }
  cases_.push_back({std::move(descriptor), std::move(solution), objective, counter_++});
}

}  // namespace cider::opt
