#include "objective_kernels.h"

#include <cmath>

namespace cider::fit::kernels {
namespace {

inline double lobe(double base, double e, double log_cap) {
  double safe = base > 0 ? base : 1.0;  // log of a positive number only
  double t = e * std::log(safe);
  t = t < log_cap ? t : log_cap;
  double v = std::exp(t);
  return base > 0 ? v : 0.0;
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

void lobe_sum(size_t n, const double* px, const double* py, const double* pz, const Lobes& l, double log_cap,
              double* spec) {
  switch (l.count) {
    case 0:
      for (size_t j = 0; j < n; ++j) spec[j] = 0;
      return;
    case 1: return lobe_sum_k<1>(n, px, py, pz, l, log_cap, spec);
    case 2: return lobe_sum_k<2>(n, px, py, pz, l, log_cap, spec);
    default: return lobe_sum_k<3>(n, px, py, pz, l, log_cap, spec);
  }
}

void lobe_sum_rotated(size_t n, const double* wix, const double* wiy, const double* wiz, const double* wox,
                      const double* woy, const double* woz, const double* frame, const Lobes& l, double log_cap,
                      double* spec, double* weight) {
  switch (l.count) {
    case 0: return lobe_sum_rotated_k<0>(n, wix, wiy, wiz, wox, woy, woz, frame, l, log_cap, spec, weight);
    case 1: return lobe_sum_rotated_k<1>(n, wix, wiy, wiz, wox, woy, woz, frame, l, log_cap, spec, weight);
    case 2: return lobe_sum_rotated_k<2>(n, wix, wiy, wiz, wox, woy, woz, frame, l, log_cap, spec, weight);
    default: return lobe_sum_rotated_k<3>(n, wix, wiy, wiz, wox, woy, woz, frame, l, log_cap, spec, weight);
  }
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

}  // namespace cider::fit::kernels
