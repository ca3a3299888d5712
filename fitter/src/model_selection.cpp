#include "cider/fit/model_selection.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "cider/fit/sample_weights.h"
#include "cider/rng.h"

namespace cider::fit {

SampleFolds SampleFolds::make(const TexelData& t, int folds, uint64_t seed) {
  const size_t n = t.size();
  // Fisher-Yates by the sample's key: a fixed permutation per (seed, texel), so neighbouring
  // samples (the same view, adjacent lamps) land in different folds.
  std::vector<size_t> order(n);
  std::iota(order.begin(), order.end(), size_t(0));
  Rng rng(seed);
  for (size_t i = n; i > 1; --i) std::swap(order[i - 1], order[std::min(i - 1, size_t(rng.uniform() * double(i)))]);
  std::vector<int> fold_of(n);
  for (size_t i = 0; i < n; ++i) fold_of[order[i]] = int(i % size_t(folds));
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

}  // namespace cider::fit
