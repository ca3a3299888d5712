#pragma once
// Subsurface-scattering plastic (glTF extension "CIDER_plastic", docs/scene-format.md): a
// rough dielectric interface (dielectric.h) around a homogeneous scattering interior that
// fills the closed mesh. Light transport inside is a volumetric random walk, as Cycles'
// random-walk SSS but with the interface's own Fresnel transmission at entry and exit
// instead of diffuse entry/exit lobes, and ended by Russian roulette rather than a bounce
// cap (a cap of 256 loses ~4% of the energy at albedo 0.999):
//   - free flights t ~ sigma_t exp(-sigma_t t), sigma_t = 1 / mean_free_path (grey);
//   - at each scattering the throughput is multiplied by the single-scattering albedo
//     (per RGB channel: exact, since sigma_t is shared by the channels) and the direction
//     drawn from the Henyey-Greenstein phase function;
//   - where a flight reaches the boundary, next-event estimation through the rough
//     interface to the lamps (the only way point lamps light the interior: a smooth
//     interface would make their contribution a delta that no shadow ray can find), then
//     the interface is sampled: internal reflection continues the walk, transmission ends it.
// Why this and not a BSSRDF: a diffusion or photon-beam profile assumes a semi-infinite
// flat medium, wrong on the thin and curved parts where translucency shows (docs/decisions.md).
#include <algorithm>
#include <cmath>
#include <nlohmann/json_fwd.hpp>
#include <numbers>
#include <optional>
#include <string>

#include "cider/dielectric.h"
#include "cider/frame.h"
#include "cider/rng.h"

namespace cider {

struct PlasticMedium {
  Vec3 albedo{0.99, 0.7, 0.4};  // single-scattering albedo of the interior, per channel, [0, 1]
  double mean_free_path = 1e-3;  // m, 1 / sigma_t
  double anisotropy = 0.0;       // Henyey-Greenstein g, (-1, 1)
  double ior = 1.5;              // interior index of refraction (outside = 1)
  double roughness = 0.1;        // GGX alpha of the interface, [0, 1]; 0 = smooth
  int rr_start = 16;             // Russian roulette from this scattering event on
  int max_events = 1000000;      // safety stop (counted, never reached in practice)

  RoughDielectric interface() const { return {ior, roughness}; }
  static PlasticMedium from_json(const nlohmann::json& j, const std::string& source);
  nlohmann::json to_json() const;
};

// Henyey-Greenstein phase function: density over the sphere of the cosine between the
// propagation direction and the scattered one, and its sampling (pbrt-v4 convention:
// g > 0 scatters forward).
double hg_phase(double cos_theta, double g);
Vec3 sample_hg(const Vec3& forward, double g, double u1, double u2);

struct WalkResult {
  enum class End { Exited, Absorbed, Lost, Truncated } end = End::Absorbed;
  Vec3 beta{0.0};    // throughput of the path that left the medium (Exited)
  Vec3 point{0.0};   // where it left
  Vec3 dir{0.0};     // its world direction outside
  int scatterings = 0;
  int boundary_hits = 0;
};

// The walk from just inside the boundary at `org`, travelling along `dir` with throughput
// `beta`. `hit(org, dir)` returns the closest boundary hit as std::optional<{SurfacePoint,
// distance}>, `boundary(sp, outward_frame, wo_local, beta)` is called at every boundary
// vertex before the interface is sampled (next-event estimation; wo_local.z < 0 points back
// into the medium), `offset` is the ray-origin offset. Deterministic given `rng`.
template <class HitFn, class BoundaryFn>
WalkResult random_walk(const PlasticMedium& m, Vec3 org, Vec3 dir, Vec3 beta, Rng& rng, HitFn&& hit,
                       BoundaryFn&& boundary, double offset) {
  const RoughDielectric surface = m.interface();
  const double sigma_t = 1.0 / m.mean_free_path;
  WalkResult r;
  for (int events = 0; events < m.max_events; ++events) {
    auto h = hit(org, dir);
    if (!h) {  // an open mesh: the walk escaped through a hole
      r.end = WalkResult::End::Lost;
      return r;
    }
    const auto& [sp, dist] = *h;
    const double t = -std::log(1.0 - rng.uniform()) / sigma_t;
    if (t < dist) {
      org += t * dir;
      beta *= m.albedo;
      ++r.scatterings;
      if (r.scatterings >= m.rr_start) {
        const double q = std::min(1.0, std::max({beta.x, beta.y, beta.z}));
        if (!(rng.uniform() < q)) {
          r.end = WalkResult::End::Absorbed;
          return r;
        }
        beta /= q;
      }
      const double u1 = rng.uniform(), u2 = rng.uniform();
      dir = sample_hg(dir, m.anisotropy, u1, u2);
      continue;
    }
    // At the boundary, seen from inside: the hit's frame faces the ray (inwards).
    ++r.boundary_hits;
    const Frame out = Frame::from_normal_tangent(-sp.shading.n, sp.shading.t);
    const Vec3 wo = out.to_local(-dir);
    boundary(sp, out, wo, beta);
    const double uc = rng.uniform(), u1 = rng.uniform(), u2 = rng.uniform();
    auto s = surface.sample(wo, uc, u1, u2);
    if (!s) {
      r.end = WalkResult::End::Absorbed;
      return r;
    }
    beta *= s->weight();
    const Vec3 wi = out.to_world(s->wi);
    // The geometric normal decides the side a ray leaves on (sp.ng faces inwards here).
    const bool leaves = glm::dot(wi, sp.ng) < 0;
    if (leaves != (s->wi.z > 0)) {  // shading and geometric normals disagree: drop
      r.end = WalkResult::End::Absorbed;
      return r;
    }
    if (leaves) {
      r.end = WalkResult::End::Exited;
      r.beta = beta;
      r.point = sp.p;
      r.dir = wi;
      return r;
    }
    org = sp.p + sp.ng * offset;  // internal reflection: stay inside
    dir = wi;
  }
  r.end = WalkResult::End::Truncated;
  return r;
}

}  // namespace cider
