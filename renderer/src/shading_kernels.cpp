#include "shading_kernels.h"

#include <algorithm>
#include <cmath>

// Compiled once per instruction-set level (cider/isa.h); shading_dispatch.cpp calls the CPU's.
namespace cider::kernels::CIDER_ISA_NAMESPACE {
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
    // The selected terms' base and exponent, contiguous (o.r, o.g and o.b are scratch until
    // the last loop writes them): the power loop vectorises; a scalar loop adds the terms
    // (GCC does not vectorise scatters on AVX2).
    double *term_base = o.r, *term_n = o.g, *term_lobe = o.b;
    size_t q = 0;
    for (size_t j = 0; j < m; ++j) {
      const uint32_t i = o.lit[j];
      o.sel[q] = uint32_t(j);
      term_base[q] = o.base[j];
      term_n[q] = ne[i];
      q += o.base[j] > mb[i];
    }
#pragma omp simd
    for (size_t t = 0; t < q; ++t)  // Lafortune::lobe_power (base > min_base >= 0), vectorised.
      term_lobe[t] = std::exp(std::fmin(term_n[t] * std::log(term_base[t]), Lafortune::kLogCap));
    for (size_t t = 0; t < q; ++t) o.spec[o.sel[t]] += term_lobe[t];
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
    double cos_h = dx * h.hx[i] + dy * h.hy[i] + dz * h.hz[i];
    double wz = dx * h.nx[i] + dy * h.ny[i] + dz * h.nz[i];
    o.dx[i] = dx;
    o.dy[i] = dy;
    o.dz[i] = dz;
    o.dist[i] = dist;
    o.wx[i] = dx * h.tx[i] + dy * h.ty[i] + dz * h.tz[i];
    o.wy[i] = dx * h.bx[i] + dy * h.by[i] + dz * h.bz[i];
    o.wz[i] = wz;
    o.w[i] = (cos_h > 0 && wz > 0) ? wz * intensity / d2 : 0.0;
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

constexpr double kPeakLog = 50.0;  // |s|^n up to e^50: ca^n of a counted lobe stays single-precision normal

bool prepare_vertex_batch(const VertexBatch& v, const VertexBatchLobes& out) {
  for (int k = 0; k < v.lobes; ++k) {
    const double *sx = v.sx[k], *sy = v.sy[k], *sz = v.sz[k], *ne = v.n[k];
    double *inv_length = out.inv_length[k], *min_ca = out.min_ca[k], *n_log_length = out.n_log_length[k];
    double* peak = out.peak[k];
#pragma omp simd
    for (size_t i = 0; i < v.count; ++i) {
      const double length = std::sqrt(sx[i] * sx[i] + sy[i] * sy[i] + sz[i] * sz[i]);
      const bool has = length > 0;
      inv_length[i] = has ? 1.0 / length : 0.0;
      // ca^n > e^-50 needs ca > 1 - 50 / n (1 - x <= e^-x); a lobe with s = 0 has none.
      min_ca[i] = has ? std::max(0.0, 1.0 - Lafortune::kNegligibleLog / ne[i]) : 2.0;
      n_log_length[i] = has ? ne[i] * std::log(length) : 0.0;
      peak[i] = std::exp(std::min(n_log_length[i], kPeakLog));
    }
  }
  bool representable = true;
  for (int k = 0; k < v.lobes; ++k)
    for (size_t i = 0; i < v.count; ++i) representable = representable && out.n_log_length[k][i] <= kPeakLog;
  return representable;
}

size_t direct_sphere_lamp(const VertexBatch& v, const SphereLamp& L, const SphereLampOut& o) {
  constexpr double kPi = std::numbers::pi;
  const size_t m = v.count;
  const double lx = L.x, ly = L.y, lz = L.z, r2 = L.r2, radiance = L.radiance;
  const uint64_t stream_hash = L.stream_hash, draw = L.draw;
  // The cone sample's numbers; its azimuth, and that angle's cos and sin, in single
  // precision (the azimuth within 2.4e-7 rad and 1-ulp sin and cos place the direction within
  // 5e-7 sin_t of the double-precision sample, sin_t at most the lamp's angular radius),
  // each in its own loop (in one GCC fuses them into a sincos it cannot vectorise).
#pragma omp simd
  for (size_t i = 0; i < m; ++i) {
    const uint64_t key = splitmix64(v.stream[i] ^ stream_hash) + draw;
    o.u1[i] = unit_double(splitmix64(key));
    o.azimuth[i] = float(2.0 * kPi * unit_double(splitmix64(key + 1)));
  }
#pragma omp simd
  for (size_t i = 0; i < m; ++i) o.cos_azimuth[i] = std::cos(o.azimuth[i]);
#pragma omp simd
  for (size_t i = 0; i < m; ++i) o.azimuth[i] = std::sin(o.azimuth[i]);
  // Pass 1: the cone the lamp subtends (the path shader's lamp_cone), the direction in it,
  // and that direction in the shading frame.
#pragma omp simd
  for (size_t i = 0; i < m; ++i) {
    const double ax0 = lx - v.px[i], ay0 = ly - v.py[i], az0 = lz - v.pz[i];
    const double dist2 = ax0 * ax0 + ay0 * ay0 + az0 * az0;
    const bool outside = dist2 > r2;
    const double dist = std::sqrt(dist2), inv = 1.0 / dist;
    const double ax = ax0 * inv, ay = ay0 * inv, az = az0 * inv;
    const double sin2 = outside ? r2 * inv * inv : 0.5;
    const double cos_max = std::sqrt(1.0 - sin2);
    const double one_minus_cos = sin2 / (1.0 + cos_max);
    const double u1 = o.u1[i];
    const double cos_t = 1.0 - u1 * one_minus_cos;
    const double sin_t = std::sqrt(std::max(0.0, u1 * one_minus_cos * (1.0 + cos_t)));
    const double px = sin_t * double(o.cos_azimuth[i]), py = sin_t * double(o.azimuth[i]);
    // Frame::from_normal(axis).to_world({px, py, cos_t}).
    const double sign = az >= 0 ? 1.0 : -1.0;
    const double a = -1.0 / (sign + az);
    const double bb = ax * ay * a;
    const double dx = (1.0 + sign * ax * ax * a) * px + bb * py + ax * cos_t;
    const double dy = sign * bb * px + (sign + ay * ay * a) * py + ay * cos_t;
    const double dz = -sign * ax * px - ay * py + az * cos_t;
    o.dist[i] = dist * cos_t - std::sqrt(std::max(0.0, r2 - dist2 * sin_t * sin_t));
    o.dx[i] = dx;
    o.dy[i] = dy;
    o.dz[i] = dz;
    const double cos_h = dx * v.hx[i] + dy * v.hy[i] + dz * v.hz[i];
    const double wz = dx * v.nx[i] + dy * v.ny[i] + dz * v.nz[i];
    o.wx[i] = dx * v.tx[i] + dy * v.ty[i] + dz * v.tz[i];
    o.wy[i] = dx * v.bx[i] + dy * v.by[i] + dz * v.bz[i];
    o.wz[i] = wz;
    const double inv_pdf_cone = 2.0 * kPi * one_minus_cos;  // the cone's solid angle
    o.inv_pdf_cone[i] = inv_pdf_cone;
    o.w[i] = outside && cos_h > 0 && wz > 0 ? wz * radiance * inv_pdf_cone : 0.0;
    o.spec[i] = 0.0;
    o.pdf_brdf[i] = v.prob_diffuse[i] * std::max(0.0, wz) / kPi;
  }
  // The vertices with the sample above both horizons (typically half): the BRDF is
  // evaluated for these only.
  size_t n_lit = 0;
  for (size_t i = 0; i < m; ++i) {
    o.lit[n_lit] = uint32_t(i);
    n_lit += (o.w[i] > 0) & !v.skip[i];
  }
  // Pass 2, per lobe: Lafortune::eval's lobe and Lafortune::pdf's lobe density from one
  // power of ca = base / |s|, the direction's cosine to the lobe's sampling axis s / |s|
  // (base = s . wi): the lobe is |s|^n ca^n, capped (Lafortune::lobe_power). Skipped where
  // neither counts: the density where ca^n < exp(-kNegligibleLog) (it changes the MIS
  // weight by less than 1e-20), the lobe where its base is below min_base (as the eval).
  // ca^n is taken in single precision from 1 - ca in double, exp(n log1p(-(1 - ca))):
  // where it exceeds e^-5 its relative error is below 1e-6. In a batch where some |s|^n
  // exceeds e^50 (a fitted lobe with |C| > 1 may), ca^n of a counted lobe can underflow
  // single precision, and both are taken in double.
  // The power loops run over the selected terms t, contiguous, gathering the vertex columns;
  // each lobe's terms are then added at their vertices by a scalar loop (GCC vectorises
  // gathers on AVX2, not scatters; and only with the selections written as products by 0 / 1
  // and fmin / fmax). o.base and o.ca are lit-space (j); o.r and o.g carry a selected term's
  // ca and base in, o.b and o.base its lobe and density term out, until pass 3 writes them.
  double *term_ca = o.r, *term_base = o.g, *term_lobe = o.b, *term_pdf = o.base;
  for (int k = 0; k < v.lobes; ++k) {
    const double *sx = v.sx[k], *sy = v.sy[k], *sz = v.sz[k], *inv_length = v.inv_length[k];
    const double *min_ca = v.min_ca[k], *mb = v.min_base[k];
#pragma omp simd
    for (size_t j = 0; j < n_lit; ++j) {
      const uint32_t i = o.lit[j];
      const double base = sx[i] * o.wx[i] + sy[i] * o.wy[i] + sz[i] * o.wz[i];
      o.base[j] = base;
      o.ca[j] = base * inv_length[i];
    }
    size_t q = 0;
    for (size_t j = 0; j < n_lit; ++j) {
      const uint32_t i = o.lit[j];
      o.sel[q] = i;
      term_ca[q] = o.ca[j];
      term_base[q] = o.base[j];
      q += (o.ca[j] > min_ca[i]) | (o.base[j] > mb[i]);
    }
    const double *ne = v.n[k], *prob = v.prob[k], *peak = v.peak[k], *n_log_length = v.n_log_length[k];
    const uint32_t* sel = o.sel;
    if (v.peak_representable) {
#pragma omp simd
      for (size_t t = 0; t < q; ++t) {
        const uint32_t i = sel[t];
        const double ca = term_ca[t], base = term_base[t];
        const float one_minus_ca = std::fmin(std::fmax(float(1.0 - ca), 0.0f), 0.99999994f);
        const double power = double(std::exp(float(ne[i]) * std::log1p(-one_minus_ca)));
        term_lobe[t] = double(base > mb[i]) * std::fmin(peak[i] * power, Lafortune::kCapValue);
        term_pdf[t] = double(ca > min_ca[i]) * prob[i] * (ne[i] + 1.0) / (2.0 * kPi) * power;
      }
    } else {
#pragma omp simd
      for (size_t t = 0; t < q; ++t) {
        const uint32_t i = sel[t];
        const double ca = term_ca[t], base = term_base[t];
        const double n_log_ca = ne[i] * std::log(std::fmax(ca, 1e-300));
        const double lobe = std::exp(std::fmin(n_log_length[i] + n_log_ca, Lafortune::kLogCap));
        term_lobe[t] = double(base > mb[i]) * lobe;
        term_pdf[t] = double(ca > min_ca[i]) * prob[i] * (ne[i] + 1.0) / (2.0 * kPi) * std::exp(n_log_ca);
      }
    }
    for (size_t t = 0; t < q; ++t) {
      o.spec[sel[t]] += term_lobe[t];
      o.pdf_brdf[sel[t]] += term_pdf[t];
    }
  }
  // Pass 3: f_r cos L_e / pdf, power-heuristic weighted: w / (1 + (pdf_brdf / pdf_cone)^2).
#pragma omp simd
  for (size_t j = 0; j < n_lit; ++j) {
    const uint32_t i = o.lit[j];
    const double ratio = o.pdf_brdf[i] * o.inv_pdf_cone[i];
    const double w = o.w[i] / (1.0 + ratio * ratio);
    o.r[j] = (v.rho_r[i] + o.spec[i]) * w;
    o.g[j] = (v.rho_g[i] + o.spec[i]) * w;
    o.b[j] = (v.rho_b[i] + o.spec[i]) * w;
  }
  return n_lit;
}

void sphere_lamp_hits(const SphereLamp& L, size_t n, const double* ox, const double* oy, const double* oz,
                      const double* dx, const double* dy, const double* dz, double* t) {
  const double lx = L.x, ly = L.y, lz = L.z, r2 = L.r2;
#pragma omp simd
  for (size_t i = 0; i < n; ++i) {
    // |oc - tc d| rather than |oc|^2 - tc^2, which cancels for a lamp far smaller than its distance.
    const double cx = lx - ox[i], cy = ly - oy[i], cz = lz - oz[i];
    const double tc = cx * dx[i] + cy * dy[i] + cz * dz[i];
    const double qx = cx - tc * dx[i], qy = cy - tc * dy[i], qz = cz - tc * dz[i];
    const double d2 = qx * qx + qy * qy + qz * qz;
    t[i] = tc > 0 && d2 <= r2 && r2 > 0 ? tc - std::sqrt(std::max(0.0, r2 - d2)) : kNoHit;
  }
}

}  // namespace cider::kernels::CIDER_ISA_NAMESPACE
