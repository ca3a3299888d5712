#pragma once
// Vectorised shading kernels (compiled with -ffast-math so that GCC maps exp/log to glibc's
// libmvec SIMD versions, <= 4 ulp). Inputs are validated before they get here: the kernels
// neither produce nor test for NaN.
#include <cstddef>
#include <cstdint>
#include <numbers>
#include <vector>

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
  const double *hx, *hy, *hz;                // the lamp's horizon (SurfacePoint::horizon, towards the viewer)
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
  const double *px, *py, *pz, *hx, *hy, *hz;               // position, the lamp's horizon (SurfacePoint::horizon)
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

// Storage of a VertexBatch: resize for n vertices (a multiple of kLanes) and up to `lobes`
// lobes, set each vertex, then batch() (which runs prepare_vertex_batch).
class VertexColumns {
 public:
  void resize(size_t n, int lobes) {
    n_ = n;
    lobes_ = lobes;
    data_.resize(size_t(kFixed + kPerLobe * lobes) * n);
    stream_.resize(n);
    skip_.assign(n, 0);
  }
  // Vertex i: a Lafortune BRDF seen in direction wo (its LobeAxes and Strategy at wo).
  void set(size_t i, const Vec3& p, const Vec3& horizon, const Frame& f, const Lafortune& brdf,
           const Lafortune::LobeAxes& axes, const Lafortune::Strategy& st, uint64_t stream) {
    const Vec3 fixed[6] = {p, horizon, f.t, f.b, f.n, brdf.rho_d / std::numbers::pi};
    for (int a = 0; a < 6; ++a)
      for (int d = 0; d < 3; ++d) col(3 * a + d)[i] = fixed[a][d];
    col(18)[i] = st.prob[0];
    stream_[i] = stream;
    for (int k = 0; k < lobes_; ++k) {
      const bool has = k < brdf.lobe_count;
      const Vec3 s = has ? axes.s[k] : Vec3(0.0);
      double* c = col(kFixed + kPerLobe * k);
      c[i] = s.x;
      c[n_ + i] = s.y;
      c[2 * n_ + i] = s.z;
      c[3 * n_ + i] = has ? brdf.lobes[k].n : 1.0;
      c[4 * n_ + i] = has ? axes.min_base[k] : 1.0;
      c[5 * n_ + i] = has ? st.prob[1 + k] : 0.0;
    }
  }
  uint8_t* skip() { return skip_.data(); }  // per vertex; 1 where the lamp is not estimated
  VertexBatch batch();

 private:
  static constexpr int kFixed = 19, kPerLobe = 10;  // per lobe 6 set by set(), 4 by prepare_vertex_batch
  double* col(int c) { return data_.data() + size_t(c) * n_; }
  size_t n_ = 0;
  int lobes_ = 0;
  std::vector<double> data_;
  std::vector<uint64_t> stream_;
  std::vector<uint8_t> skip_;
};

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

// Storage of a SphereLampOut for up to n vertices.
class SphereLampBuffers {
 public:
  void resize(size_t n) {
    n_ = n;
    d_.resize(17 * n);
    lit_.resize(n);
    sel_.resize(n);
    azimuth_.resize(n);
    cos_azimuth_.resize(n);
  }
  SphereLampOut out() {
    double* o = d_.data();
    auto c = [&](int k) { return o + size_t(k) * n_; };
    return {c(0),  c(1),  c(2),  c(3),  lit_.data(), c(4),  c(5),  c(6),           c(7),           c(8),          c(9),
            c(10), c(11), c(12), c(13), c(14),       c(15), c(16), sel_.data(), azimuth_.data(), cos_azimuth_.data()};
  }

 private:
  size_t n_ = 0;
  std::vector<double> d_;
  std::vector<uint32_t> lit_, sel_;
  std::vector<float> azimuth_, cos_azimuth_;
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
