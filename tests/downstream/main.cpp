// Linked against an installed cider::fitter: recovers a known one-lobe texel with LM and
// prints the BRDF's relative error (tests/test_install.sh checks it).
#include <cmath>
#include <cstdio>

#include "cider/fit/surface.h"
#include "cider/fit/synthetic.h"

int main() {
  using namespace cider::fit;
  Params truth;
  truth.rho_d = {0.3, 0.4, 0.5};
  truth.lobe_count = 1;
  const double c = std::pow(0.2 * 12 / (2 * 3.141592653589793), 1.0 / 10);
  truth.lobes[0] = {-c, -c, c, 10};
  const TexelData t = synthesize(truth, rig_like_directions({0.02, 0.06, 0.02}, {0.5, 0.4, 0.77}, {0.84, 0, -0.54}));
  const TexelFit f = fit_texel(t, preset("paper-ceramic", Method::LM), nullptr);
  const double error = brdf_error(f.params, truth).relative;
  std::printf("downstream: %zu samples, LM BRDF relative error %.3g (%s)\n", t.size(), error, f.run.message.c_str());
  return error < 1e-6 ? 0 : 1;
}
