#pragma once
// Shared lobes (docs/fitting.md, "Shared lobes"; the `+share` suffix): texels of one material
// share lobe shapes even where only some of them saw a lobe. After the per-texel fits, a texel
// whose samples missed a lobe (its fitted lobe's coverage below kShareCoverage) takes that
// lobe's shape (C, n: the same sharpness rank) as the mean over `neighbours` donors (texels
// whose every lobe was seen): of the kShareCandidates x `neighbours` nearest in fitted rho_d
// (the same material has the same colour), those whose lobes best predict the texel's own
// samples (two materials of one colour differ in the lobes the texel does see). It is then
// refitted by LM with that lobe fixed; the refit is kept unless it makes the texel a poor fit.
// Texels that saw their lobes are not changed, so real spatial variation stays; a sharp
// material boundary stays sharp.
#include <string>
#include <vector>

#include "cider/fit/surface.h"

namespace cider::fit {

// A lobe counts as seen when some sample reached this fraction of its peak (lobe_coverage).
inline constexpr double kShareCoverage = 0.5;
// Candidates per donor kept: the nearest in rho_d, screened by how well their lobes predict
// the receiver's samples.
inline constexpr size_t kShareCandidates = 4;

struct ShareSummary {
  size_t donors = 0, receivers = 0;
  std::vector<size_t> changed;  // the receivers whose refit was kept, ascending

  uint64_t evaluations = 0;
};

// `texels` the samples (weighted here as the settings say), `fits` their fits in the same
// order, changed in place. Deterministic (independent of the thread count).
ShareSummary share_lobes(const std::vector<TexelData>& texels, std::vector<TexelFit>& fits, const FitSettings& s);

}  // namespace cider::fit
