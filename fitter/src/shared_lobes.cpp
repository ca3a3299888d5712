#include "cider/fit/shared_lobes.h"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <numeric>
#include <optional>

namespace cider::fit {
namespace {

// Lobe indices of p by ascending n (the rank a lobe is matched by across texels).
std::vector<int> by_sharpness(const Params& p) {
  std::vector<int> order(size_t(p.lobe_count));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return p.lobes[a].n < p.lobes[b].n; });
  return order;
}

bool lafortune_fit(const TexelFit& f) { return has_fit(f.status) && f.params.family == Family::Lafortune; }

// Lobe k of p alone (no diffuse term), as lobe_coverage measures it.
double coverage_of(const LafortuneLobe& l, const Params& p, const TexelData& t) {
  Params one = p;
  one.lobe_count = 1;
  one.lobes[0] = l;
  return lobe_coverage(one, t)[0];
}

}  // namespace

ShareSummary share_lobes(const std::vector<TexelData>& texels, std::vector<TexelFit>& fits, const FitSettings& s) {
  ShareSummary sum;
  const size_t n = fits.size();
  const int K = s.model.lobes;
  // Each fitted texel's lobes in sharpness order (indices) and their coverage on its own
  // samples, in that order.
  std::vector<std::vector<int>> rank(n);
  std::vector<std::vector<double>> coverage(n);
  tbb::parallel_for(size_t(0), n, [&](size_t i) {
    if (!lafortune_fit(fits[i])) return;
    const std::vector<double> c = lobe_coverage(fits[i].params, texels[i]);
    rank[i] = by_sharpness(fits[i].params);
    for (int k : rank[i]) coverage[i].push_back(c[size_t(k)]);
  });
  // Donors: every lobe of the full model seen, a good fit. Receivers: a lobe unseen, or fewer
  // lobes than the model (model selection gave none where the samples could not see one).
  std::vector<size_t> donors, receivers;
  for (size_t i = 0; i < n; ++i) {
    if (!lafortune_fit(fits[i])) continue;
    const double least = coverage[i].empty() ? 0.0 : *std::min_element(coverage[i].begin(), coverage[i].end());
    const bool full = fits[i].lobes == K;
    if (full && least >= kShareCoverage && fits[i].status == TexelStatus::Ok) donors.push_back(i);
    else if (!full || least < kShareCoverage) receivers.push_back(i);
  }
  sum.donors = donors.size();
  sum.receivers = receivers.size();
  if (donors.empty() || receivers.empty()) return sum;

  std::vector<uint64_t> evals(receivers.size(), 0);
  std::vector<std::optional<TexelFit>> refits(receivers.size());
  tbb::parallel_for(size_t(0), receivers.size(), [&](size_t r) {
    const size_t i = receivers[r];
    const TexelFit& own = fits[i];
    TexelData t = texels[i];
    set_sample_weights(t, s.sample_weights, "share: texel " + std::to_string(t.id));
    // The nearest donors in fitted rho_d (ties by texel order), then of those the k whose
    // lobes best predict this texel's own samples (rho_d solved in closed form, the texel's
    // normal kept): rho_d alone cannot tell two glazes of one colour apart, and the lobes a
    // texel's samples do see (a broad lobe, a sharp lobe's flank) can.
    std::vector<std::pair<double, size_t>> near;
    near.reserve(donors.size());
    for (size_t d : donors) {
      const Vec3 diff = fits[d].params.rho_d - own.params.rho_d;
      near.push_back({glm::dot(diff, diff), d});
    }
    const size_t k = std::min(near.size(), size_t(s.share_neighbours));
    const size_t screened = std::min(near.size(), kShareCandidates * k);
    std::partial_sort(near.begin(), near.begin() + std::ptrdiff_t(screened), near.end());
    near.resize(screened);
    {
      ModelSpec m = s.model;
      m.lobes = K;
      m.normals = own.normals;
      m.project_diffuse = true;
      const Objective predict(t, m);
      std::vector<double> x(size_t(m.dim()));
      for (auto& [score, d] : near) {
        Params p = own.params;
        p.lobe_count = K;
        for (int q = 0; q < K; ++q) p.lobes[q] = fits[d].params.lobes[q];
        pack(m, p, x.data());
        score = predict.value(x.data());
        evals[r] += 1;
      }
      std::stable_sort(near.begin(), near.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    }
    // The donors' mean lobe at each sharpness rank (C and ln n).
    std::vector<LafortuneLobe> shared(static_cast<size_t>(K));
    for (int q = 0; q < K; ++q) {
      std::array<double, 4> mean{0, 0, 0, 0};
      for (size_t m = 0; m < k; ++m) {
        const size_t d = near[m].second;
        const LafortuneLobe& l = fits[d].params.lobes[rank[d][size_t(q)]];
        mean[0] += l.cx;
        mean[1] += l.cy;
        mean[2] += l.cz;
        mean[3] += std::log(l.n);
      }
      for (double& v : mean) v /= double(k);
      shared[size_t(q)] = {mean[0], mean[1], mean[2], std::exp(mean[3])};
    }
    // The texel's own lobes keep their ranks (its broadest first); one takes the shared lobe
    // of its rank where it is unseen, or where the shared lobe is: samples that never reach
    // the material's lobe could not have fitted it (a broad fitted lobe is seen by its
    // samples whatever they missed). A texel with fewer lobes than the model gains the
    // sharper shared ones its samples do not see either. The rest is refitted by LM with
    // those fixed.
    std::vector<bool> shared_unseen(static_cast<size_t>(K));
    for (size_t q = 0; q < shared.size(); ++q) shared_unseen[q] = coverage_of(shared[q], own.params, t) < kShareCoverage;
    Params start = own.params;
    std::vector<int> fixed;
    for (size_t q = 0; q < rank[i].size(); ++q)
      if (coverage[i][q] < kShareCoverage || shared_unseen[q]) {
        start.lobes[rank[i][q]] = shared[q];
        fixed.push_back(rank[i][q]);
      }
    for (int q = own.lobes; q < K; ++q)
      if (shared_unseen[size_t(q)]) {
        start.lobes[start.lobe_count] = shared[size_t(q)];
        fixed.push_back(start.lobe_count++);
      }
    if (fixed.empty()) return;
    // The texel's model, under the method's own peak bound (s.model's): without it the free
    // lobes, refitted by LM, run off towards grazing directions no sample constrains
    // (docs/decisions.md).
    ModelSpec full = s.model;
    full.lobes = start.lobe_count;
    full.normals = own.normals;
    full.project_diffuse = false;
    opt::BoxBounds box;
    s.bounds.lower_upper(full, box.lo, box.hi);
    std::vector<double> x(size_t(full.dim()));
    pack(full, start, x.data());
    for (size_t j = 0; j < x.size(); ++j) x[j] = std::clamp(x[j], box.lo[j], box.hi[j]);
    for (int l : fixed)
      for (int c = 0; c < 4; ++c) {
        const size_t at = size_t(full.lobe_offset(l) + c);
        box.lo[at] = box.hi[at] = x[at];
      }
    const Objective obj(t, full);
    const opt::RunRecord run = opt::levenberg_marquardt(
        [&](const double* p, double* res, double* jac) { obj.residuals(p, res, jac); }, 3 * int(t.size()), box, x, s.lm);
    evals[r] += run.evaluations;
    TexelFit f = own;
    f.params = unpack(full, run.x.data());
    f.lobes = full.lobes;
    f.objective = obj.value(run.x.data());
    f.rms = unweighted_rms(f.params, t);
    f.status = judge_fit(f.params, t, f.rms, full.dim() - 4 * int(fixed.size()));
    // Kept unless the shared lobe contradicts the texel's own samples so much that it becomes
    // a poor fit (another material of the same colour).
    if (f.status == TexelStatus::PoorFit && own.status != TexelStatus::PoorFit) return;
    f.run.evaluations += run.evaluations;
    f.run.message = std::to_string(fixed.size()) + (fixed.size() == 1 ? " lobe" : " lobes") + " shared from the " +
                    std::to_string(k) + " of the " + std::to_string(screened) +
                    " nearest texels in rho_d that saw theirs that best predict its samples; " + own.run.message;
    refits[r] = std::move(f);
  });
  for (size_t r = 0; r < receivers.size(); ++r) {
    sum.evaluations += evals[r];
    if (!refits[r]) continue;
    fits[receivers[r]] = std::move(*refits[r]);
    sum.changed.push_back(receivers[r]);
  }
  return sum;
}

}  // namespace cider::fit
