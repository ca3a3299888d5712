#include "shading_kernels.h"

#include <algorithm>
#include <cmath>

namespace cider::kernels {
namespace {

// Pass 3: the BRDF of the lit hits only. Per lobe, the bases are computed for all lit hits,
// and exp(n log base) only for those above min_base: a sharp lobe is far from most lamp
// directions, so its powers (the expensive part) are mostly skipped.
void shade_lit(const HitBatch& h, size_t m, const PointLampOut& o) {
#pragma omp simd
  for (size_t j = 0; j < m; ++j) o.spec[j] = 0.0;
  for (int k = 0; k < h.lobes; ++k) {
    const double *sx = h.sx[k], *sy = h.sy[k], *sz = h.sz[k], *ne = h.n[k], *mb = h.min_base[k];
#pragma omp simd
    for (size_t j = 0; j < m; ++j) {
      const uint32_t i = o.lit[j];
      o.base[j] = sx[i] * o.wx[i] + sy[i] * o.wy[i] + sz[i] * o.wz[i];
    }
    size_t q = 0;
    for (size_t j = 0; j < m; ++j) {
      o.sel[q] = uint32_t(j);
      q += o.base[j] > mb[o.lit[j]];
    }
#pragma omp simd
    for (size_t t = 0; t < q; ++t) {
      const uint32_t j = o.sel[t];
      // Lafortune::lobe_power (base > min_base >= 0), vectorised.
      o.spec[j] += std::exp(std::min(ne[o.lit[j]] * std::log(o.base[j]), Lafortune::kLogCap));
    }
  }
#pragma omp simd
  for (size_t j = 0; j < m; ++j) {
    const uint32_t i = o.lit[j];
    const double w = o.w[i];
    o.r[j] = (h.rho_r[i] + o.spec[j]) * w;
    o.g[j] = (h.rho_g[i] + o.spec[j]) * w;
    o.b[j] = (h.rho_b[i] + o.spec[j]) * w;
  }
}

}  // namespace

size_t direct_point_lamp(const HitBatch& h, double lx, double ly, double lz, double intensity, const PointLampOut& o) {
  const size_t n = h.count;
  // Pass 1: geometry of every hit towards the lamp.
#pragma omp simd
  for (size_t i = 0; i < n; ++i) {
    double dx = lx - h.px[i], dy = ly - h.py[i], dz = lz - h.pz[i];
    double d2 = dx * dx + dy * dy + dz * dz;
    double dist = std::sqrt(d2);
    double inv = 1.0 / dist;
    dx *= inv;
    dy *= inv;
    dz *= inv;
    double cos_g = dx * h.ngx[i] + dy * h.ngy[i] + dz * h.ngz[i];
    double wz = dx * h.nx[i] + dy * h.ny[i] + dz * h.nz[i];
    o.dx[i] = dx;
    o.dy[i] = dy;
    o.dz[i] = dz;
    o.dist[i] = dist;
    o.wx[i] = dx * h.tx[i] + dy * h.ty[i] + dz * h.tz[i];
    o.wy[i] = dx * h.bx[i] + dy * h.by[i] + dz * h.bz[i];
    o.wz[i] = wz;
    o.w[i] = (cos_g > 0 && wz > 0) ? wz * intensity / d2 : 0.0;
  }
  // Pass 2: compact the lit hits (typically under half of them) so that the expensive
  // lobe powers are evaluated only where they count.
  size_t m = 0;
  for (size_t i = 0; i < n; ++i) {
    o.lit[m] = uint32_t(i);
    m += o.w[i] > 0;
  }
  shade_lit(h, m, o);
  return m;
}

}  // namespace cider::kernels
