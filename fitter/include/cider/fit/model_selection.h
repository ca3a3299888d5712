#pragma once
// Choosing each texel's model from its own samples (docs/fitting.md, "Choosing the model per
// texel"; the criterion's reasons in docs/decisions.md): K-fold cross-validation over the
// texel's samples. Each candidate is fitted to all samples by the method; its folds are
// refitted by LM from that fit, each without its held-out samples, and predict them. A richer
// candidate replaces the current choice only when its summed held-out loss is lower by more
// than a relative margin.
#include <cstdint>
#include <vector>

#include "cider/fit/model.h"
#include "cider/opt/lm.h"

namespace cider::fit {

// A texel's samples split into folds by a seeded shuffle (balanced: fold sizes differ by at
// most one). test[k] holds fold k's samples, train[k] all the others; test_level[k] each test
// sample's level, the scale of its held-out loss: mean |I| over the channels plus 0.1 x the
// texel's median of it (a floor for samples near zero).
struct SampleFolds {
  std::vector<TexelData> train, test;
  std::vector<std::vector<double>> test_level;
  static SampleFolds make(const TexelData& t, int folds, uint64_t seed);
  // Folds of whole views instead (samples sharing wo: one camera pose), min(folds, views)
  // of them, none when the texel was seen from one view: what a held-out view asks of a model.
  static SampleFolds by_view(const TexelData& t, int folds, uint64_t seed);
};

// A held-out sample's loss is at most this: a prediction off by twice the sample's level is a
// miss, however far off, so one wild extrapolation (a lobe no training sample of the fold
// constrains) cannot outweigh every other sample.
inline constexpr double kMaxHeldOutLoss = 4.0;

// Per held-out sample (fold 0's test samples, then fold 1's, ...): the squared error summed
// over the channels of model `m` (full layout: rho_d not projected) refitted by LM on the
// fold's training samples from `x`, over the squared test level, capped at
// kMaxHeldOutLoss. Adds LM's evaluations to `evaluations`.
std::vector<double> held_out_losses(const SampleFolds& folds, const ModelSpec& m, const Bounds& b,
                                    const std::vector<double>& x, const opt::LmSettings& lm, uint64_t& evaluations);

// Whether `rich` predicts the held-out samples better than `simple` (losses of the same
// samples): its summed loss is below (1 - margin) times the simpler one's.
bool predicts_better(const std::vector<double>& rich, const std::vector<double>& simple, double margin);

// Whether `rich` improves on `simple` sample by sample (losses of the same samples): the mean
// of the differences simple_j - rich_j is more than z standard errors (their standard
// deviation / sqrt(count)) above 0. A paired one-sided test: an improvement carried by a few
// samples while the rest get no better is not one. z = 0: always true.
bool improves_consistently(const std::vector<double>& rich, const std::vector<double>& simple, double z);

}  // namespace cider::fit
