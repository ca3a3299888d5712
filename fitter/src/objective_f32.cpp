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
    vf base = simd::fma(l.cx[k], px, simd::fma(l.cy[k], py, l.cz[k] * pz));
    vi positive = base > 0.0f;
    vf safe = simd::select(positive, base, simd::splat(1.0f));
    vf y = simd::vmax(simd::vmin(l.n[k] * simd::log2(safe), cap2), simd::splat(-126.0f));
    s += (vf)(positive & (vi)simd::exp2(y));
  }
  return s;
}

// The same sums on every level: samples are taken kBlock at a time (kRegs registers of the
// level's lanes), each of the kBlock virtual lanes accumulates the same samples in the same
// order, and the lanes are added in lane order. With contraction off and the fused operations
// written out (simd::fma), every level computes the same float operations: the objective is
// bit-identical across levels.
constexpr size_t kBlock = kPadLanes;
constexpr size_t kRegs = kBlock / kLanes;
static_assert(kBlock % kLanes == 0);

struct Sums {
  vf v[kRegs] = {};
  double total() const {  // virtual lane r * kLanes + i, in order
    double t = 0;
    for (size_t r = 0; r < kRegs; ++r)
      for (size_t i = 0; i < kLanes; ++i) t += double(v[r][i]);
    return t;
  }
};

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
  Sums sr, sg, sb, ww;
  const size_t n = s.padded();
  for (size_t block = 0; block < n; block += kBlock)
    for (size_t q = 0; q < kRegs; ++q) {
      const size_t j = block + q * kLanes;
      vf sp, w;
      if constexpr (Rotated) {
        vf i0 = simd::load(s[SamplesF32::Wix] + j), i1 = simd::load(s[SamplesF32::Wiy] + j),
           i2 = simd::load(s[SamplesF32::Wiz] + j);
        vf o0 = simd::load(s[SamplesF32::Wox] + j), o1 = simd::load(s[SamplesF32::Woy] + j),
           o2 = simd::load(s[SamplesF32::Woz] + j);
        auto row = [&](int r, vf a, vf b, vf c) { return simd::fma(f[3 * r], a, simd::fma(f[3 * r + 1], b, f[3 * r + 2] * c)); };
        vf ix = row(0, i0, i1, i2), iy = row(1, i0, i1, i2), iz = row(2, i0, i1, i2);
        vf ox = row(0, o0, o1, o2), oy = row(1, o0, o1, o2), oz = row(2, o0, o1, o2);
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
        sr.v[q] = simd::fma(w, simd::load(R + j) - ws, sr.v[q]);
        sg.v[q] = simd::fma(w, simd::load(G + j) - ws, sg.v[q]);
        sb.v[q] = simd::fma(w, simd::load(B + j) - ws, sb.v[q]);
        ww.v[q] = simd::fma(w, w, ww.v[q]);
      } else {
        vf a = simd::fma(-w, float(rho[0]) + sp, simd::load(R + j)), c = simd::fma(-w, float(rho[1]) + sp, simd::load(G + j)),
           d = simd::fma(-w, float(rho[2]) + sp, simd::load(B + j));
        sr.v[q] += simd::fma(a, a, simd::fma(c, c, d * d));
      }
    }
  if constexpr (!Project) return sr.total();
  const double sww = ww.total(), inv = sww > 0 ? 1.0 / sww : 0.0;
  const double sums[3] = {sr.total(), sg.total(), sb.total()};
  for (int c = 0; c < 3; ++c) rho[c] = std::clamp(sums[c] * inv, 0.0, std::numbers::inv_pi);
  const vf r0 = simd::splat(float(rho[0])), r1 = simd::splat(float(rho[1])), r2 = simd::splat(float(rho[2]));
  Sums e;
  for (size_t block = 0; block < n; block += kBlock)
    for (size_t q = 0; q < kRegs; ++q) {
      const size_t j = block + q * kLanes;
      vf sp = simd::load(spec + j), w = simd::load(weight + j);
      vf a = simd::fma(-w, r0 + sp, simd::load(R + j)), c = simd::fma(-w, r1 + sp, simd::load(G + j)),
         d = simd::fma(-w, r2 + sp, simd::load(B + j));
      e.v[q] += simd::fma(a, a, simd::fma(c, c, d * d));
    }
  return e.total();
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
