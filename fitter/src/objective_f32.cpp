#include "objective_f32.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <new>
#include <numbers>
#include <type_traits>

#include "simd_f32.h"

// Compiled once per instruction-set level (cider/isa.h); kernel_dispatch.cpp calls the CPU's.
namespace cider::fit::kernels::CIDER_ISA_NAMESPACE {
using simd::kLanes;
static_assert(kPadLanes % kLanes == 0);
using simd::vf;
using simd::vi;

namespace {

struct LobesF32 {
  vf cx[3], cy[3], cz[3], n[3];
};

template <int K>
inline vf lobe_sum(const LobesF32& l, vf px, vf py, vf pz, vf cap2) {
  vf s = simd::splat(0.0f);
  for (int k = 0; k < K; ++k) {
    vf base = l.cx[k] * px + l.cy[k] * py + l.cz[k] * pz;
    vi positive = base > 0.0f;
    vf safe = simd::select(positive, base, simd::splat(1.0f));
    vf y = simd::vmax(simd::vmin(l.n[k] * simd::log2(safe), cap2), simd::splat(-126.0f));
    s += (vf)(positive & (vi)simd::exp2(y));
  }
  return s;
}

// Pass 1: spec and weight per sample into the scratch arrays, with the projection's sums.
// Pass 2 (after rho is known): the squared error.
template <int K, bool Rotated, bool Project>
double objective_k(const SamplesF32& s, const Lobes& lobes, const double* frame, double log_cap, double rho[3]) {
  LobesF32 l;
  for (int k = 0; k < K; ++k) {
    l.cx[k] = simd::splat(float(lobes.cx[k]));
    l.cy[k] = simd::splat(float(lobes.cy[k]));
    l.cz[k] = simd::splat(float(lobes.cz[k]));
    l.n[k] = simd::splat(float(lobes.n[k]));
  }
  const vf cap2 = simd::splat(float(log_cap / std::numbers::ln2));
  vf f[9];
  if (Rotated)
    for (int q = 0; q < 9; ++q) f[q] = simd::splat(float(frame[q]));
  float* spec = s.scratch(SamplesF32::Spec);
  float* weight = s.scratch(SamplesF32::Weight);
  const float *R = s[SamplesF32::R], *G = s[SamplesF32::G], *B = s[SamplesF32::B], *M = s[SamplesF32::Mask];
  vf sr{}, sg{}, sb{}, ww{};
  const size_t n = s.padded();
  for (size_t j = 0; j < n; j += kLanes) {
    vf sp, w;
    if constexpr (Rotated) {
      vf i0 = simd::load(s[SamplesF32::Wix] + j), i1 = simd::load(s[SamplesF32::Wiy] + j),
         i2 = simd::load(s[SamplesF32::Wiz] + j);
      vf o0 = simd::load(s[SamplesF32::Wox] + j), o1 = simd::load(s[SamplesF32::Woy] + j),
         o2 = simd::load(s[SamplesF32::Woz] + j);
      vf ix = f[0] * i0 + f[1] * i1 + f[2] * i2, iy = f[3] * i0 + f[4] * i1 + f[5] * i2,
         iz = f[6] * i0 + f[7] * i1 + f[8] * i2;
      vf ox = f[0] * o0 + f[1] * o1 + f[2] * o2, oy = f[3] * o0 + f[4] * o1 + f[5] * o2,
         oz = f[6] * o0 + f[7] * o1 + f[8] * o2;
      vi above = (iz > 0.0f) & (oz > 0.0f);
      sp = (vf)(above & (vi)lobe_sum<K>(l, ix * ox, iy * oy, iz * oz, cap2));
      // Zero below the new horizon and in the padding (InvWiz 0 there).
      w = (vf)(above & (vi)(iz * simd::load(s[SamplesF32::InvWiz] + j)));
    } else {
      sp = lobe_sum<K>(l, simd::load(s[SamplesF32::Px] + j), simd::load(s[SamplesF32::Py] + j),
                       simd::load(s[SamplesF32::Pz] + j), cap2);
      w = simd::load(M + j);
    }
    if constexpr (Project) {
      simd::store(spec + j, sp);
      simd::store(weight + j, w);
      vf ws = w * sp;
      sr += w * (simd::load(R + j) - ws);
      sg += w * (simd::load(G + j) - ws);
      sb += w * (simd::load(B + j) - ws);
      ww += w * w;
    } else {
      vf a = simd::load(R + j) - w * (float(rho[0]) + sp), c = simd::load(G + j) - w * (float(rho[1]) + sp),
         d = simd::load(B + j) - w * (float(rho[2]) + sp);
      sr += a * a + c * c + d * d;
    }
  }
  if constexpr (!Project) return simd::hsum(sr);
  const double sww = simd::hsum(ww), inv = sww > 0 ? 1.0 / sww : 0.0;
  const double sums[3] = {simd::hsum(sr), simd::hsum(sg), simd::hsum(sb)};
  for (int c = 0; c < 3; ++c) rho[c] = std::clamp(sums[c] * inv, 0.0, std::numbers::inv_pi);
  const vf r0 = simd::splat(float(rho[0])), r1 = simd::splat(float(rho[1])), r2 = simd::splat(float(rho[2]));
  vf e{};
  for (size_t j = 0; j < n; j += kLanes) {
    vf sp = simd::load(spec + j), w = simd::load(weight + j);
    vf a = simd::load(R + j) - w * (r0 + sp), c = simd::load(G + j) - w * (r1 + sp), d = simd::load(B + j) - w * (r2 + sp);
    e += a * a + c * c + d * d;
  }
  return simd::hsum(e);
}

template <int K>
double dispatch_k(const SamplesF32& s, const Lobes& l, const double* frame, double log_cap, bool project, double rho[3]) {
  if (frame)
    return project ? objective_k<K, true, true>(s, l, frame, log_cap, rho) : objective_k<K, true, false>(s, l, frame, log_cap, rho);
  return project ? objective_k<K, false, true>(s, l, frame, log_cap, rho) : objective_k<K, false, false>(s, l, frame, log_cap, rho);
}

}  // namespace

size_t float_lanes() { return kLanes; }

double objective_f32(const SamplesF32& s, const Lobes& l, const double* frame, double log_cap, bool project,
                     double rho_over_pi[3]) {
  switch (l.count) {
    case 0: return dispatch_k<0>(s, l, frame, log_cap, project, rho_over_pi);
    case 1: return dispatch_k<1>(s, l, frame, log_cap, project, rho_over_pi);
    case 2: return dispatch_k<2>(s, l, frame, log_cap, project, rho_over_pi);
    default: return dispatch_k<3>(s, l, frame, log_cap, project, rho_over_pi);
  }
}

}  // namespace cider::fit::kernels::CIDER_ISA_NAMESPACE
