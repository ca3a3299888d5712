#pragma once
// Vectorised shading kernels (compiled with -ffast-math so that GCC maps exp/log to glibc's
// libmvec SIMD versions, <= 4 ulp). Inputs are validated before they get here: the kernels
// neither produce nor test for NaN.
#include <cstddef>
#include <cstdint>

#include "cider/lafortune.h"
#include "cider/rng.h"

namespace cider::kernels {

constexpr int kMaxLobes = Lafortune::kMaxLobes;
// Doubles per widest vector (AVX-512); callers pad a batch to a multiple to keep it vectorised.
constexpr size_t kLanes = 8;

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

// Path vertices with a Lafortune BRDF seen from above their horizon (one depth of a tile's
// paths), structure of arrays, for next-event estimates towards sphere lamps. Per lobe k:
// s = C (x) wo (Lafortune::LobeAxes; Lafortune::Strategy's sampling axis is s / |s|), the
// exponent, min_base and Strategy's selection probability; vertices with fewer lobes have s = 0.
struct VertexBatch {
  size_t count = 0;
  int lobes = 0;
  const double *px, *py, *pz, *ngx, *ngy, *ngz;               // position, outward geometric normal
  const double *tx, *ty, *tz, *bx, *by, *bz, *nx, *ny, *nz;  // shading frame (world)
  const double *rho_r, *rho_g, *rho_b, *prob_diffuse;        // rho_d / pi, Strategy's diffuse probability
  const double *sx[kMaxLobes], *sy[kMaxLobes], *sz[kMaxLobes], *n[kMaxLobes], *min_base[kMaxLobes], *prob[kMaxLobes];
  const uint64_t* stream;  // per vertex: its path's stream prefix (hash_ids of pixel and sample)
  const uint8_t* skip;     // per vertex: 1 where the lamp is no longer estimated on its path
  // Set by prepare_vertex_batch: per lobe 1 / |s|, the cosine to s / |s| below which
  // ca^n < exp(-kNegligibleLog), n ln|s| and |s|^n (exp(min(n ln|s|, 50))), and whether
  // every |s|^n is below e^50 (so that |s|^n ca^n is formed as a product).
  const double *inv_length[kMaxLobes], *min_ca[kMaxLobes], *n_log_length[kMaxLobes], *peak[kMaxLobes];
  bool peak_representable = true;
};

// Vertices [first, first + count) of a batch.
VertexBatch chunk(const VertexBatch& v, size_t first, size_t count);

// What the lamps share (the columns VertexBatch::inv_length, min_ca, n_log_length, peak),
// computed once per batch; returns peak_representable.
struct VertexBatchLobes {
  double *inv_length[kMaxLobes], *min_ca[kMaxLobes], *n_log_length[kMaxLobes], *peak[kMaxLobes];
};
bool prepare_vertex_batch(const VertexBatch& v, const VertexBatchLobes& out);

// A sphere lamp: centre, squared radius, radiance I / (pi r^2); a vertex's cone sample uses
// SplitMixStream numbers draw and draw + 1 of the stream hash_ids_extend(prefix, id) =
// splitmix64(prefix ^ stream_hash), stream_hash = splitmix64(id).
struct SphereLamp {
  double x, y, z, r2, radiance;
  uint64_t stream_hash, draw;
};

// Results (per vertex, arrays of VertexBatch::count) and scratch of direct_sphere_lamp.
struct SphereLampOut {
  double *dx, *dy, *dz, *dist;  // sampled direction (world), distance to the lamp's surface
  uint32_t* lit;                // compacted: the vertices not skipped, the sample above both horizons
  double *r, *g, *b;            // for lit[j]: f_r cos(theta_i) L_e / pdf_cone, power-heuristic
                                // weighted against the BRDF's sampling density
  double *wx, *wy, *wz, *w, *inv_pdf_cone, *spec, *pdf_brdf, *ca, *u1, *base;  // scratch
  uint32_t* sel;                                                             // scratch
  float *azimuth, *cos_azimuth;                                              // scratch
};

// Next-event estimates of every vertex of the batch towards one sphere lamp by uniform cone
// sampling, before visibility: the vectorised form of the path shader's direct() for
// Lafortune vertices. Returns the number of lit vertices.
size_t direct_sphere_lamp(const VertexBatch& v, const SphereLamp& lamp, const SphereLampOut& out);

// The distance along each ray i < n (origin o, unit direction d) to the sphere lamp's
// surface, or kNoHit where it misses (hit_lamp of the path shader, vectorised).
constexpr double kNoHit = 1e300;
void sphere_lamp_hits(const SphereLamp& lamp, size_t n, const double* ox, const double* oy, const double* oz,
                      const double* dx, const double* dy, const double* dz, double* t);

}  // namespace cider::kernels
