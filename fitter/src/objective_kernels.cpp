#include "objective_kernels.h"

#include <algorithm>
#include <type_traits>

#include "simd_f64.h"

// Compiled once per instruction-set level (cider/isa.h); kernel_dispatch.cpp calls the CPU's.
// Explicit vectors of the level's width (simd_f64.h), contraction off, SLEEF's deterministic
// exp / log and sums in a fixed 8-way order: every level computes the same doubles.
namespace cider::fit::kernels::CIDER_ISA_NAMESPACE {
namespace {
using simd64::kLanes;
using simd64::vd;
using simd64::vl;
using simd64::splat;
using simd64::select;

// Samples kLanes at a time: body(block), block.count < kLanes only in the last one. Loads of
// a short block fill the missing lanes (`fill`: a value that keeps the arithmetic finite) and
// stores write only `count` lanes.
template <bool Full>
struct Block {
  size_t j, count;
  vd in(const double* p, double fill = 0.0) const {
    if constexpr (Full) return simd64::load(p + j);
    return simd64::load(p + j, count, fill);
  }
  void out(double* p, vd v) const {
    if constexpr (Full)
      simd64::store(p + j, v);
    else
      simd64::store(p + j, v, count);
  }
};
// Full blocks, then the short one (the body is instantiated for each, without a test per load).
template <class F>
inline void blocks(size_t n, F&& body) {
  size_t j = 0;
  for (; j + kLanes <= n; j += kLanes) body(Block<true>{j, kLanes});
  if (j < n) body(Block<false>{j, n - j});
}

// The lobe and what its derivatives need: dc = n lobe / base (times p_q gives d lobe / d C_q)
// and dn = n lobe ln base (d lobe / d ln n); both 0 where the base is clamped or the cap holds.
[[gnu::always_inline]] inline vd lobe_grad(vd base, vd e, vd log_cap, vd& dc, vd& dn) {
  const vl positive = base > 0.0;
  const vd safe = select(positive, base, splat(1.0));
  const vd lb = simd64::log(safe);
  vd t = e * lb;
  const vl live = positive & (t < log_cap);
  t = simd64::vmin(t, log_cap);
  const vd v = simd64::exp(t);
  const vd g = select(live, e * v, splat(0.0));
  dc = g / safe;
  dn = g * lb;
  return select(positive, v, splat(0.0));
}
[[gnu::always_inline]] inline vd lobe(vd base, vd e, vd log_cap) {
  vd dc, dn;
  return lobe_grad(base, e, log_cap, dc, dn);
}

struct LobesF64 {
  vd cx[3], cy[3], cz[3], n[3], cap;
  LobesF64(const Lobes& l, double log_cap, int K) : cap(splat(log_cap)) {
    for (int k = 0; k < K; ++k) cx[k] = splat(l.cx[k]), cy[k] = splat(l.cy[k]), cz[k] = splat(l.cz[k]), n[k] = splat(l.n[k]);
  }
  vd base(int k, vd px, vd py, vd pz) const { return cx[k] * px + cy[k] * py + cz[k] * pz; }
};

template <int K>
void lobe_sum_jacobian_k(size_t n, const double* px_, const double* py_, const double* pz_, const Lobes& lobes,
                         double log_cap, double* spec, double* d) {
  const LobesF64 l(lobes, log_cap, K);
  blocks(n, [&](const auto& b) {
    const vd px = b.in(px_), py = b.in(py_), pz = b.in(pz_);
    vd s = splat(0.0);
    for (int k = 0; k < K; ++k) {
      vd dc, dn;
      s += lobe_grad(l.base(k, px, py, pz), l.n[k], l.cap, dc, dn);
      b.out(d + (4 * k + 0) * n, dc * px);
      b.out(d + (4 * k + 1) * n, dc * py);
      b.out(d + (4 * k + 2) * n, dc * pz);
      b.out(d + (4 * k + 3) * n, dn);
    }
    b.out(spec, s);
  });
}

template <int K>
void lobe_sum_rotated_jacobian_k(size_t n, const double* wix, const double* wiy, const double* wiz, const double* wox,
                                 const double* woy, const double* woz, const double* f, const double* fa,
                                 const double* fb, const Lobes& lobes, double log_cap, double* spec, double* weight,
                                 double* d) {
  const LobesF64 l(lobes, log_cap, K);
  double* ds_a = d + 4 * K * n;
  double* ds_b = ds_a + n;
  double* dw_a = ds_b + n;
  double* dw_b = dw_a + n;
  auto row = [](const double* m, int q, vd a, vd b, vd c) { return splat(m[3 * q]) * a + splat(m[3 * q + 1]) * b + splat(m[3 * q + 2]) * c; };
  blocks(n, [&](const auto& blk) {
    const vd i0 = blk.in(wix), i1 = blk.in(wiy), i2 = blk.in(wiz, 1.0), o0 = blk.in(wox), o1 = blk.in(woy), o2 = blk.in(woz, 1.0);
    vd wi[3], wo[3], pa[3], pb[3];
    for (int q = 0; q < 3; ++q) wi[q] = row(f, q, i0, i1, i2), wo[q] = row(f, q, o0, o1, o2);
    // d(wi'_q wo'_q)/da and /db per axis q.
    for (int q = 0; q < 3; ++q) {
      pa[q] = row(fa, q, i0, i1, i2) * wo[q] + wi[q] * row(fa, q, o0, o1, o2);
      pb[q] = row(fb, q, i0, i1, i2) * wo[q] + wi[q] * row(fb, q, o0, o1, o2);
    }
    const vd px = wi[0] * wo[0], py = wi[1] * wo[1], pz = wi[2] * wo[2];
    const vl above = (wi[2] > 0.0) & (wo[2] > 0.0);
    const vd on = select(above, splat(1.0), splat(0.0));
    vd s = splat(0.0), sa = splat(0.0), sb = splat(0.0);
    for (int k = 0; k < K; ++k) {
      vd dc, dn;
      s += lobe_grad(l.base(k, px, py, pz), l.n[k], l.cap, dc, dn);
      dc *= on;
      blk.out(d + (4 * k + 0) * n, dc * px);
      blk.out(d + (4 * k + 1) * n, dc * py);
      blk.out(d + (4 * k + 2) * n, dc * pz);
      blk.out(d + (4 * k + 3) * n, dn * on);
      // d base / da = sum_q C_q d(wi'_q wo'_q)/da (the horizon test is piecewise constant).
      sa += dc * l.base(k, pa[0], pa[1], pa[2]);
      sb += dc * l.base(k, pb[0], pb[1], pb[2]);
    }
    const vd inv_z = 1.0 / i2;
    blk.out(spec, select(above, s, splat(0.0)));
    blk.out(weight, select(above, wi[2] * inv_z, splat(0.0)));
    blk.out(ds_a, sa);
    blk.out(ds_b, sb);
    blk.out(dw_a, on * row(fa, 2, i0, i1, i2) * inv_z);
    blk.out(dw_b, on * row(fb, 2, i0, i1, i2) * inv_z);
  });
}

template <int K>
void lobe_sum_k(size_t n, const double* px, const double* py, const double* pz, const Lobes& lobes, double log_cap,
                double* spec) {
  const LobesF64 l(lobes, log_cap, K);
  blocks(n, [&](const auto& b) {
    const vd x = b.in(px), y = b.in(py), z = b.in(pz);
    vd s = splat(0.0);
    for (int k = 0; k < K; ++k) s += lobe(l.base(k, x, y, z), l.n[k], l.cap);
    b.out(spec, s);
  });
}

template <int K>
void lobe_sum_rotated_k(size_t n, const double* wix, const double* wiy, const double* wiz, const double* wox,
                        const double* woy, const double* woz, const double* f, const Lobes& lobes, double log_cap,
                        double* spec, double* weight) {
  const LobesF64 l(lobes, log_cap, K);
  auto row = [&](int q, vd a, vd b, vd c) { return splat(f[3 * q]) * a + splat(f[3 * q + 1]) * b + splat(f[3 * q + 2]) * c; };
  blocks(n, [&](const auto& blk) {
    const vd i0 = blk.in(wix), i1 = blk.in(wiy), i2 = blk.in(wiz, 1.0), o0 = blk.in(wox), o1 = blk.in(woy), o2 = blk.in(woz, 1.0);
    const vd ix = row(0, i0, i1, i2), iy = row(1, i0, i1, i2), iz = row(2, i0, i1, i2);
    const vd ox = row(0, o0, o1, o2), oy = row(1, o0, o1, o2), oz = row(2, o0, o1, o2);
    const vd px = ix * ox, py = iy * oy, pz = iz * oz;
    vd s = splat(0.0);
    for (int k = 0; k < K; ++k) s += lobe(l.base(k, px, py, pz), l.n[k], l.cap);
    // Zero below the new horizon, else the irradiance ratio cos(new normal) / cos(given).
    const vl above = (iz > 0.0) & (oz > 0.0);
    const vd v = select(above, iz / i2, splat(0.0));
    blk.out(spec, select(v > 0.0, s, splat(0.0)));
    blk.out(weight, v);
  });
}

// Sums in a fixed 8-way order (virtual lanes j mod 8, added pairwise): the same on every level.
constexpr size_t kSumLanes = 8;
inline double total(const double (&acc)[kSumLanes]) {
  return ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
}
template <class F>
inline void sum_lanes(size_t n, F&& term) {  // term(j, lane)
  size_t j = 0;
  for (; j + kSumLanes <= n; j += kSumLanes)
    for (size_t l = 0; l < kSumLanes; ++l) term(j + l, l);
  for (size_t l = 0; j < n; ++j, ++l) term(j, l);
}

}  // namespace

namespace {
// Calls f(std::integral_constant<int, K>) for the lobe count (the kernels are unrolled per K).
template <class F>
void with_lobe_count(int count, F&& f) {
  switch (count) {
    case 0: return f(std::integral_constant<int, 0>{});
    case 1: return f(std::integral_constant<int, 1>{});
    case 2: return f(std::integral_constant<int, 2>{});
    default: return f(std::integral_constant<int, 3>{});
  }
}
}  // namespace

void lobe_sum(size_t n, const double* px, const double* py, const double* pz, const Lobes& l, double log_cap,
              double* spec) {
  with_lobe_count(l.count, [&](auto K) { lobe_sum_k<decltype(K)::value>(n, px, py, pz, l, log_cap, spec); });
}

void lobe_sum_rotated(size_t n, const double* wix, const double* wiy, const double* wiz, const double* wox,
                      const double* woy, const double* woz, const double* frame, const Lobes& l, double log_cap,
                      double* spec, double* weight) {
  with_lobe_count(l.count, [&](auto K) {
    lobe_sum_rotated_k<decltype(K)::value>(n, wix, wiy, wiz, wox, woy, woz, frame, l, log_cap, spec, weight);
  });
}

void lobe_sum_jacobian(size_t n, const double* px, const double* py, const double* pz, const Lobes& l,
                       double log_cap, double* spec, double* d) {
  with_lobe_count(l.count, [&](auto K) { lobe_sum_jacobian_k<decltype(K)::value>(n, px, py, pz, l, log_cap, spec, d); });
}

void lobe_sum_rotated_jacobian(size_t n, const double* wix, const double* wiy, const double* wiz,
                               const double* wox, const double* woy, const double* woz, const double* frame,
                               const double* frame_a, const double* frame_b, const Lobes& l, double log_cap,
                               double* spec, double* weight, double* d) {
  with_lobe_count(l.count, [&](auto K) {
    lobe_sum_rotated_jacobian_k<decltype(K)::value>(n, wix, wiy, wiz, wox, woy, woz, frame, frame_a, frame_b, l, log_cap, spec,
                                     weight, d);
  });
}

double squared_error(size_t n, const double* __restrict r, const double* __restrict g, const double* __restrict b,
                     const double* __restrict spec, const double* __restrict valid, const double* rho) {
  const double dr = rho[0], dg = rho[1], db = rho[2];
  double e[kSumLanes] = {};
  if (!valid) {
    sum_lanes(n, [&](size_t j, size_t l) {
      const double s = spec[j];
      const double a = r[j] - dr - s, c = g[j] - dg - s, d = b[j] - db - s;
      e[l] += a * a + c * c + d * d;
    });
    return total(e);
  }
  sum_lanes(n, [&](size_t j, size_t l) {
    const double v = valid[j], s = spec[j];
    const double a = r[j] - v * (dr + s), c = g[j] - v * (dg + s), d = b[j] - v * (db + s);
    e[l] += a * a + c * c + d * d;
  });
  return total(e);
}

double diffuse_projection(size_t n, const double* __restrict r, const double* __restrict g,
                          const double* __restrict b, const double* __restrict spec, const double* __restrict valid,
                          double* rho) {
  // Minimises sum_j (I_j - w_j (rho + s_j))^2: rho = sum w (I - w s) / sum w^2.
  double sr[kSumLanes] = {}, sg[kSumLanes] = {}, sb[kSumLanes] = {}, ww[kSumLanes] = {}, cnt[kSumLanes] = {};
  sum_lanes(n, [&](size_t j, size_t l) {
    const double v = valid ? valid[j] : 1.0, s = v * spec[j];
    sr[l] += v * (r[j] - s);
    sg[l] += v * (g[j] - s);
    sb[l] += v * (b[j] - s);
    ww[l] += v * v;
    cnt[l] += v > 0 ? 1.0 : 0.0;
  });
  const double w2 = total(ww), inv = w2 > 0 ? 1.0 / w2 : 0.0;
  rho[0] = total(sr) * inv;
  rho[1] = total(sg) * inv;
  rho[2] = total(sb) * inv;
  return total(cnt);
}

void exp_array(size_t n, const double* __restrict x, double* __restrict out) {
  blocks(n, [&](const auto& b) { b.out(out, simd64::exp(b.in(x))); });
}
void log_array(size_t n, const double* __restrict x, double* __restrict out) {
  blocks(n, [&](const auto& b) { b.out(out, simd64::log(b.in(x, 1.0))); });
}

}  // namespace cider::fit::kernels::CIDER_ISA_NAMESPACE
