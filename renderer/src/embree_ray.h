#pragma once
// One way to fill an Embree ray from double-precision origin and direction (the scene's
// single-ray queries and the integrator's counting tracer share it).
#include <embree3/rtcore.h>

#include "cider/frame.h"

namespace cider {

inline RTCRay make_ray(const Vec3& o, const Vec3& d, float tfar) {
  RTCRay r;
  r.org_x = float(o.x); r.org_y = float(o.y); r.org_z = float(o.z);
  r.dir_x = float(d.x); r.dir_y = float(d.y); r.dir_z = float(d.z);
  r.tnear = 0.0f; r.tfar = tfar; r.time = 0.0f; r.mask = 0xFFFFFFFFu; r.id = 0; r.flags = 0;
  return r;
}

}  // namespace cider
