#pragma once
// Vectorised shading kernels (compiled with -ffast-math so that GCC maps exp/log to glibc's
// libmvec SIMD versions, <= 4 ulp). Inputs are validated before they get here: the kernels
// neither produce nor test for NaN.
#include <cstddef>
#include <cstdint>

#include "cider/lafortune.h"

namespace cider::kernels {

constexpr int kMaxLobes = Lafortune::kMaxLobes;

// A tile's primary hits, structure of arrays. Lobe k of hit i: base = s_k . wi (s_k = C_k
// (x) wo in the shading frame), skipped below min_base; hits with fewer lobes have s = 0.
struct HitBatch {
  size_t count = 0;
  int lobes = 0;  // max lobe count over the batch
  const double *px, *py, *pz;                // position (world)
  const double *ngx, *ngy, *ngz;             // geometric normal (world, towards the viewer)
  const double *tx, *ty, *tz, *bx, *by, *bz, *nx, *ny, *nz;  // shading frame (world)
  const double *rho_r, *rho_g, *rho_b;       // rho_d / pi
  const double *sx[kMaxLobes], *sy[kMaxLobes], *sz[kMaxLobes], *n[kMaxLobes], *min_base[kMaxLobes];
};

// Scratch and results of direct_point_lamp; every array holds HitBatch::count entries.
struct PointLampOut {
  double *dx, *dy, *dz, *dist;  // per hit: unit direction and distance to the lamp
  double *wx, *wy, *wz, *w;     // per hit: direction in the shading frame, cos * I / d^2
  uint32_t* lit;                // compacted: the hits with the lamp above both horizons
  double *r, *g, *b;            // compacted: f_r cos I / d^2 for lit[j]
  double *base, *spec;          // scratch, compacted
  uint32_t* sel;                // scratch
};

// Direct lighting from a point lamp before visibility. Returns m, the number of hits with
// the lamp above both their horizons; for j < m, hit lit[j] receives
// (r, g, b)[j] = f_r(wi, wo) cos(theta_i) I / d^2 if its shadow ray is unoccluded.
size_t direct_point_lamp(const HitBatch& h, double lx, double ly, double lz, double intensity, const PointLampOut& out);

}  // namespace cider::kernels
