#include "cider/fit/model_selection.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <numeric>

#include "cider/fit/sample_weights.h"
#include "cider/rng.h"

namespace cider::fit {

namespace {
// The folds of `t` given each sample's fold.
SampleFolds split(const TexelData& t, const std::vector<int>& fold_of, int folds) {
  const size_t n = t.size();
  const std::vector<double> level = sample_levels(t);
  SampleFolds out;
  out.train.resize(size_t(folds));
  out.test.resize(size_t(folds));
  out.test_level.resize(size_t(folds));
  for (int k = 0; k < folds; ++k) {
    out.train[size_t(k)].id = out.test[size_t(k)].id = t.id;
    for (size_t j = 0; j < n; ++j) {
      const double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
      const double rgb[3] = {t.r[j], t.g[j], t.b[j]};
      TexelData& part = (fold_of[j] == k ? out.test : out.train)[size_t(k)];
      part.add(wi, wo, rgb);
      if (!t.weight.empty() && fold_of[j] != k) part.weight.push_back(t.weight[j]);
      if (fold_of[j] == k) out.test_level[size_t(k)].push_back(level[j]);
    }
  }
  return out;
}

// A seeded Fisher-Yates permutation of 0 .. n-1.
std::vector<size_t> shuffled(size_t n, uint64_t seed) {
  std::vector<size_t> order(n);
  std::iota(order.begin(), order.end(), size_t(0));
  Rng rng(seed);
  for (size_t i = n; i > 1; --i) std::swap(order[i - 1], order[std::min(i - 1, size_t(rng.uniform() * double(i)))]);
  return order;
}
}  // namespace

SampleFolds SampleFolds::make(const TexelData& t, int folds, uint64_t seed) {
  // A fixed permutation per (seed, texel), so neighbouring samples (the same view, adjacent
  // lamps) land in different folds.
  const std::vector<size_t> order = shuffled(t.size(), seed);
  std::vector<int> fold_of(t.size());
  for (size_t i = 0; i < order.size(); ++i) fold_of[order[i]] = int(i % size_t(folds));
  return split(t, fold_of, folds);
}

SampleFolds SampleFolds::by_view(const TexelData& t, int folds, uint64_t seed) {
  // A view is a viewing direction: every sample of one texel seen from one camera pose shares
  // wo exactly (the resampler writes it per texel and view).
  std::vector<std::array<double, 3>> views;
  std::vector<size_t> view_of(t.size());
  for (size_t j = 0; j < t.size(); ++j) {
    const std::array<double, 3> wo{t.wox[j], t.woy[j], t.woz[j]};
    size_t v = 0;
    while (v < views.size() && !(std::abs(views[v][0] - wo[0]) < 1e-6 && std::abs(views[v][1] - wo[1]) < 1e-6 &&
                                 std::abs(views[v][2] - wo[2]) < 1e-6))
      ++v;
    if (v == views.size()) views.push_back(wo);
    view_of[j] = v;
  }
  const int k = std::min<int>(folds, int(views.size()));
  if (k < 2) return {};  // one view: nothing to hold out
  const std::vector<size_t> order = shuffled(views.size(), seed);
  std::vector<int> fold_of_view(views.size());
  for (size_t i = 0; i < order.size(); ++i) fold_of_view[order[i]] = int(i % size_t(k));
  std::vector<int> fold_of(t.size());
  for (size_t j = 0; j < t.size(); ++j) fold_of[j] = fold_of_view[view_of[j]];
  return split(t, fold_of, k);
}

std::vector<double> held_out_losses(const SampleFolds& folds, const ModelSpec& m, const Bounds& b,
                                    const std::vector<double>& x, const opt::LmSettings& lm, uint64_t& evaluations) {
  opt::BoxBounds box;
  b.lower_upper(m, box.lo, box.hi);
  std::vector<double> out, r;
  for (size_t k = 0; k < folds.test.size(); ++k) {
    const Objective train(folds.train[k], m), test(folds.test[k], m);
    const opt::RunRecord fit = opt::levenberg_marquardt(
        [&](const double* p, double* res, double* jac) { train.residuals(p, res, jac); }, 3 * int(folds.train[k].size()),
        box, x, lm);
    evaluations += fit.evaluations;
    r.resize(3 * test.samples());
    test.residuals(fit.x.data(), r.data());
    for (size_t j = 0; j < test.samples(); ++j) {
      const double level = folds.test_level[k][j];
      const double loss = (r[3 * j] * r[3 * j] + r[3 * j + 1] * r[3 * j + 1] + r[3 * j + 2] * r[3 * j + 2]) / (level * level);
      out.push_back(std::min(loss, kMaxHeldOutLoss));
    }
  }
  return out;
}

bool predicts_better(const std::vector<double>& rich, const std::vector<double>& simple, double margin) {
  double sum_rich = 0, sum_simple = 0;
  for (double v : rich) sum_rich += v;
  for (double v : simple) sum_simple += v;
  return sum_rich < (1 - margin) * sum_simple;
}

bool improves_consistently(const std::vector<double>& rich, const std::vector<double>& simple, double z) {
  if (z <= 0) return true;
  if (rich.size() != simple.size() || rich.size() < 2) return false;
  double sum = 0, sum2 = 0;
  for (size_t j = 0; j < rich.size(); ++j) {
    const double d = simple[j] - rich[j];
    sum += d;
    sum2 += d * d;
  }
  const double n = double(rich.size()), mean = sum / n;
  const double variance = std::max(0.0, (sum2 - n * mean * mean) / (n - 1));
  return mean > z * std::sqrt(variance / n);
}

}  // namespace cider::fit
