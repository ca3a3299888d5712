// The shading kernels' entry points: each calls the kernels of kernel_isa()'s level
// (shading_kernels.cpp is compiled once per level into the namespaces isa_<level>, cider/isa.h).
#include "cider/isa.h"
#include "shading_kernels.h"

namespace cider::kernels {

#define CIDER_DECLARE_SHADING_KERNELS(ns)                      \
  namespace ns {                                               \
  decltype(kernels::direct_point_lamp) direct_point_lamp;      \
  decltype(kernels::prepare_vertex_batch) prepare_vertex_batch; \
  decltype(kernels::direct_sphere_lamp) direct_sphere_lamp;    \
  decltype(kernels::sphere_lamp_hits) sphere_lamp_hits;        \
  }
CIDER_FOR_EACH_ISA_NAMESPACE(CIDER_DECLARE_SHADING_KERNELS)

size_t direct_point_lamp(const HitBatch& h, double lx, double ly, double lz, double intensity, const PointLampOut& out) {
  CIDER_ISA_DISPATCH(direct_point_lamp, h, lx, ly, lz, intensity, out);
}
bool prepare_vertex_batch(const VertexBatch& v, const VertexBatchLobes& out) {
  CIDER_ISA_DISPATCH(prepare_vertex_batch, v, out);
}
size_t direct_sphere_lamp(const VertexBatch& v, const SphereLamp& lamp, const SphereLampOut& out) {
  CIDER_ISA_DISPATCH(direct_sphere_lamp, v, lamp, out);
}
void sphere_lamp_hits(const SphereLamp& lamp, size_t n, const double* ox, const double* oy, const double* oz,
                      const double* dx, const double* dy, const double* dz, double* t) {
  CIDER_ISA_DISPATCH(sphere_lamp_hits, lamp, n, ox, oy, oz, dx, dy, dz, t);
}

}  // namespace cider::kernels
