#include <algorithm>
#include <cstdlib>
#include <new>

#include "objective_f32.h"

namespace cider::fit::kernels {

void SamplesF32::Free::operator()(float* p) const { std::free(p); }

SamplesF32::SamplesF32(const TexelData& t) : n_(t.size()), padded_((t.size() + kPadLanes - 1) / kPadLanes * kPadLanes) {
  const size_t bytes = std::max<size_t>(1, size_t(kArrays) * padded_) * sizeof(float);
  float* p = static_cast<float*>(std::aligned_alloc(64, (bytes + 63) / 64 * 64));
  if (!p) throw std::bad_alloc();
  data_.reset(p);
  std::fill(p, p + size_t(kArrays) * padded_, 0.0f);
  for (size_t j = 0; j < n_; ++j) {
    scratch(Px)[j] = float(t.wix[j] * t.wox[j]);
    scratch(Py)[j] = float(t.wiy[j] * t.woy[j]);
    scratch(Pz)[j] = float(t.wiz[j] * t.woz[j]);
    scratch(Wix)[j] = float(t.wix[j]);
    scratch(Wiy)[j] = float(t.wiy[j]);
    scratch(Wiz)[j] = float(t.wiz[j]);
    scratch(Wox)[j] = float(t.wox[j]);
    scratch(Woy)[j] = float(t.woy[j]);
    scratch(Woz)[j] = float(t.woz[j]);
    // With sample weights s_j the data are scaled by s_j and the model's factor (Mask, or the
    // irradiance ratio through InvWiz) carries s_j: residuals s_j (I - f), as Objective.
    const double s = t.weight.empty() ? 1.0 : t.weight[j];
    scratch(InvWiz)[j] = float(s / t.wiz[j]);  // wi.z > 0 in every sample (TexelData::validate)
    scratch(R)[j] = float(s * t.r[j]);
    scratch(G)[j] = float(s * t.g[j]);
    scratch(B)[j] = float(s * t.b[j]);
    scratch(Mask)[j] = float(s);
  }
}

}  // namespace cider::fit::kernels
