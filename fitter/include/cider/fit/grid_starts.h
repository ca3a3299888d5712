#pragma once
// Global starting points for a Lafortune fit by variable projection over a grid of exponents
// (docs/fitting.md, "mslm"). With every lobe Phong-like (C = (-c, -c, c), the lobe
// c^n (-wi_x wo_x - wi_y wo_y + wi_z wo_z)^n) and its exponent fixed, the model is linear in
// rho_d / pi (per channel) and in each lobe's amplitude a = c^n: weighted least squares gives
// them in closed form from the samples' moments, so every exponent combination of the grid
// is scored exactly, and the best few seed a local search.
#include <vector>

#include "cider/fit/model.h"
#include "cider/fit/texel.h"

namespace cider::fit {

struct GridStart {
  Params params;     // rho_d, the lobes (Phong-like), no normal offset
  double objective;  // the weighted squared error of params on the texel's samples
};

// The exponents the grid tries: powers of two from bounds.n_lo to bounds.n_hi.
std::vector<double> grid_exponents(const Bounds& b);

// The `keep` best grid points of model m (m.lobes lobes, 1 or 2; the lobes in increasing n),
// best first, amplitudes and rho_d clamped to the bounds (a lobe's amplitude also to the peak
// bound (n + 2) / (2 pi) when m.peak_bound) and each scored after clamping. Uses t's sample
// weights when it has them.
std::vector<GridStart> phong_grid_starts(const TexelData& t, const ModelSpec& m, const Bounds& b, size_t keep);

}  // namespace cider::fit
