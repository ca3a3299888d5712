#include "objective_kernels.h"

#include <cmath>
#include <type_traits>

// Compiled once per instruction-set level (cider/isa.h); kernel_dispatch.cpp calls the CPU's.
namespace cider::fit::kernels::CIDER_ISA_NAMESPACE {
namespace {

// The lobe and what its derivatives need: dc = n lobe / base (times p_q gives d lobe / d C_q)
// and dn = n lobe ln base (d lobe / d ln n); both 0 where the base is clamped or the cap holds.
inline double lobe_grad(double base, double e, double log_cap, double& dc, double& dn) {
  const bool positive = base > 0;
  double safe = positive ? base : 1.0;
  double lb = std::log(safe);
  double t = e * lb;
  const bool live = positive && t < log_cap;
  t = t < log_cap ? t : log_cap;
  double v = std::exp(t);
  double g = live ? e * v : 0.0;
  dc = g / safe;
  dn = g * lb;
  return positive ? v : 0.0;
}

// The lobe alone (the compiler drops the derivatives' arithmetic).
inline double lobe(double base, double e, double log_cap) {
  double dc, dn;
  return lobe_grad(base, e, log_cap, dc, dn);
}

template <int K>
void lobe_sum_jacobian_k(size_t n, const double* __restrict px, const double* __restrict py,
                         const double* __restrict pz, const Lobes& l, double log_cap, double* __restrict spec,
                         double* __restrict d) {
#pragma omp simd
  for (size_t j = 0; j < n; ++j) {
    double s = 0;
    for (int k = 0; k < K; ++k) {
      double dc, dn;
      s += lobe_grad(l.cx[k] * px[j] + l.cy[k] * py[j] + l.cz[k] * pz[j], l.n[k], log_cap, dc, dn);
      d[(4 * k + 0) * n + j] = dc * px[j];
      d[(4 * k + 1) * n + j] = dc * py[j];
      d[(4 * k + 2) * n + j] = dc * pz[j];
      d[(4 * k + 3) * n + j] = dn;
    }
    spec[j] = s;
  }
}

template <int K>
void lobe_sum_rotated_jacobian_k(size_t n, const double* __restrict wix, const double* __restrict wiy,
                                 const double* __restrict wiz, const double* __restrict wox,
                                 const double* __restrict woy, const double* __restrict woz, const double* f,
                                 const double* fa, const double* fb, const Lobes& l, double log_cap,
                                 double* __restrict spec, double* __restrict weight, double* __restrict d) {
  double* __restrict ds_a = d + 4 * K * n;
  double* __restrict ds_b = ds_a + n;
  double* __restrict dw_a = ds_b + n;
  double* __restrict dw_b = dw_a + n;
#pragma omp simd
  for (size_t j = 0; j < n; ++j) {
    const double i0 = wix[j], i1 = wiy[j], i2 = wiz[j], o0 = wox[j], o1 = woy[j], o2 = woz[j];
    double wi[3], wo[3], pa[3], pb[3];
    for (int q = 0; q < 3; ++q) {
      wi[q] = f[3 * q] * i0 + f[3 * q + 1] * i1 + f[3 * q + 2] * i2;
      wo[q] = f[3 * q] * o0 + f[3 * q + 1] * o1 + f[3 * q + 2] * o2;
    }
    // d(wi'_q wo'_q)/da and /db per axis q.
    for (int q = 0; q < 3; ++q) {
      double ia = fa[3 * q] * i0 + fa[3 * q + 1] * i1 + fa[3 * q + 2] * i2;
      double oa = fa[3 * q] * o0 + fa[3 * q + 1] * o1 + fa[3 * q + 2] * o2;
      double ib = fb[3 * q] * i0 + fb[3 * q + 1] * i1 + fb[3 * q + 2] * i2;
      double ob = fb[3 * q] * o0 + fb[3 * q + 1] * o1 + fb[3 * q + 2] * o2;
      pa[q] = ia * wo[q] + wi[q] * oa;
      pb[q] = ib * wo[q] + wi[q] * ob;
    }
    const double px = wi[0] * wo[0], py = wi[1] * wo[1], pz = wi[2] * wo[2];
    const bool above = wi[2] > 0 && wo[2] > 0;
    const double on = above ? 1.0 : 0.0;
    double s = 0, sa = 0, sb = 0;
    for (int k = 0; k < K; ++k) {
      double dc, dn;
      s += lobe_grad(l.cx[k] * px + l.cy[k] * py + l.cz[k] * pz, l.n[k], log_cap, dc, dn);
      dc *= on;
      d[(4 * k + 0) * n + j] = dc * px;
      d[(4 * k + 1) * n + j] = dc * py;
      d[(4 * k + 2) * n + j] = dc * pz;
      d[(4 * k + 3) * n + j] = dn * on;
      // d base / da = sum_q C_q d(wi'_q wo'_q)/da (the horizon test is piecewise constant).
      sa += dc * (l.cx[k] * pa[0] + l.cy[k] * pa[1] + l.cz[k] * pa[2]);
      sb += dc * (l.cx[k] * pb[0] + l.cy[k] * pb[1] + l.cz[k] * pb[2]);
    }
    const double inv_z = 1.0 / i2;
    spec[j] = above ? s : 0.0;
    weight[j] = above ? wi[2] * inv_z : 0.0;
    ds_a[j] = sa;
    ds_b[j] = sb;
    dw_a[j] = on * (fa[6] * i0 + fa[7] * i1 + fa[8] * i2) * inv_z;
    dw_b[j] = on * (fb[6] * i0 + fb[7] * i1 + fb[8] * i2) * inv_z;
  }
}

template <int K>
void lobe_sum_k(size_t n, const double* __restrict px, const double* __restrict py, const double* __restrict pz,
                const Lobes& l, double log_cap, double* __restrict spec) {
#pragma omp simd
  for (size_t j = 0; j < n; ++j) {
    double s = 0;
    for (int k = 0; k < K; ++k) s += lobe(l.cx[k] * px[j] + l.cy[k] * py[j] + l.cz[k] * pz[j], l.n[k], log_cap);
    spec[j] = s;
  }
}

template <int K>
void lobe_sum_rotated_k(size_t n, const double* __restrict wix, const double* __restrict wiy,
                        const double* __restrict wiz, const double* __restrict wox, const double* __restrict woy,
                        const double* __restrict woz, const double* f, const Lobes& l, double log_cap,
                        double* __restrict spec, double* __restrict weight) {
  const double t0 = f[0], t1 = f[1], t2 = f[2], b0 = f[3], b1 = f[4], b2 = f[5], n0 = f[6], n1 = f[7], n2 = f[8];
#pragma omp simd
  for (size_t j = 0; j < n; ++j) {
    double ix = t0 * wix[j] + t1 * wiy[j] + t2 * wiz[j];
    double iy = b0 * wix[j] + b1 * wiy[j] + b2 * wiz[j];
    double iz = n0 * wix[j] + n1 * wiy[j] + n2 * wiz[j];
    double ox = t0 * wox[j] + t1 * woy[j] + t2 * woz[j];
    double oy = b0 * wox[j] + b1 * woy[j] + b2 * woz[j];
    double oz = n0 * wox[j] + n1 * woy[j] + n2 * woz[j];
    double px = ix * ox, py = iy * oy, pz = iz * oz;
    double s = 0;
    for (int k = 0; k < K; ++k) s += lobe(l.cx[k] * px + l.cy[k] * py + l.cz[k] * pz, l.n[k], log_cap);
    // Zero below the new horizon, else the irradiance ratio cos(new normal) / cos(given).
    double v = (iz > 0 && oz > 0) ? iz / wiz[j] : 0.0;
    spec[j] = v > 0 ? s : 0.0;
    weight[j] = v;
  }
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
  double e = 0;
  if (!valid) {
#pragma omp simd reduction(+ : e)
    for (size_t j = 0; j < n; ++j) {
      double s = spec[j];
      double a = r[j] - dr - s, c = g[j] - dg - s, d = b[j] - db - s;
      e += a * a + c * c + d * d;
    }
    return e;
  }
#pragma omp simd reduction(+ : e)
  for (size_t j = 0; j < n; ++j) {
    double v = valid[j], s = spec[j];
    double a = r[j] - v * (dr + s), c = g[j] - v * (dg + s), d = b[j] - v * (db + s);
    e += a * a + c * c + d * d;
  }
  return e;
}

double diffuse_projection(size_t n, const double* __restrict r, const double* __restrict g,
                          const double* __restrict b, const double* __restrict spec, const double* __restrict valid,
                          double* rho) {
  // Minimises sum_j (I_j - w_j (rho + s_j))^2: rho = sum w (I - w s) / sum w^2.
  double sr = 0, sg = 0, sb = 0, ww = 0, cnt = 0;
#pragma omp simd reduction(+ : sr, sg, sb, ww, cnt)
  for (size_t j = 0; j < n; ++j) {
    double v = valid ? valid[j] : 1.0, s = v * spec[j];
    sr += v * (r[j] - s);
    sg += v * (g[j] - s);
    sb += v * (b[j] - s);
    ww += v * v;
    cnt += v > 0 ? 1.0 : 0.0;
  }
  double inv = ww > 0 ? 1.0 / ww : 0.0;
  rho[0] = sr * inv;
  rho[1] = sg * inv;
  rho[2] = sb * inv;
  return cnt;
}

void exp_array(size_t n, const double* __restrict x, double* __restrict out) {
#pragma omp simd
  for (size_t j = 0; j < n; ++j) out[j] = std::exp(x[j]);
}
void log_array(size_t n, const double* __restrict x, double* __restrict out) {
#pragma omp simd
  for (size_t j = 0; j < n; ++j) out[j] = std::log(x[j]);
}

}  // namespace cider::fit::kernels::CIDER_ISA_NAMESPACE
