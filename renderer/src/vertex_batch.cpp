// The batches' column bookkeeping (not hot: once per batch; the kernels are shading_kernels.cpp).
#include "shading_kernels.h"

namespace cider::kernels {

VertexBatch chunk(const VertexBatch& v, size_t first, size_t count) {
  VertexBatch c = v;
  c.count = count;
  for (const double** col : {&c.px, &c.py, &c.pz, &c.hx, &c.hy, &c.hz, &c.tx, &c.ty, &c.tz, &c.bx, &c.by, &c.bz,
                             &c.nx, &c.ny, &c.nz, &c.rho_r, &c.rho_g, &c.rho_b, &c.prob_diffuse})
    *col += first;
  for (int k = 0; k < v.lobes; ++k)
    for (const double** col : {&c.sx[k], &c.sy[k], &c.sz[k], &c.n[k], &c.min_base[k], &c.prob[k], &c.inv_length[k],
                               &c.min_ca[k], &c.n_log_length[k], &c.peak[k]})
      *col += first;
  c.stream += first;
  c.skip += first;
  return c;
}

VertexBatch VertexColumns::batch() {
  VertexBatch b;
  b.count = n_;
  b.lobes = lobes_;
  const double** fixed[kFixed] = {&b.px, &b.py, &b.pz, &b.hx, &b.hy, &b.hz, &b.tx, &b.ty, &b.tz, &b.bx,
                                  &b.by, &b.bz, &b.nx, &b.ny, &b.nz, &b.rho_r, &b.rho_g, &b.rho_b, &b.prob_diffuse};
  for (int c = 0; c < kFixed; ++c) *fixed[c] = col(c);
  VertexBatchLobes prepared;
  for (int k = 0; k < lobes_; ++k) {
    const int c = kFixed + kPerLobe * k;
    b.sx[k] = col(c);
    b.sy[k] = col(c + 1);
    b.sz[k] = col(c + 2);
    b.n[k] = col(c + 3);
    b.min_base[k] = col(c + 4);
    b.prob[k] = col(c + 5);
    b.inv_length[k] = prepared.inv_length[k] = col(c + 6);
    b.min_ca[k] = prepared.min_ca[k] = col(c + 7);
    b.n_log_length[k] = prepared.n_log_length[k] = col(c + 8);
    b.peak[k] = prepared.peak[k] = col(c + 9);
  }
  b.stream = stream_.data();
  b.skip = skip_.data();
  b.peak_representable = prepare_vertex_batch(b, prepared);
  return b;
}

}  // namespace cider::kernels
