#pragma once
// Subsurface-scattering plastic (glTF extension "CIDER_plastic", docs/scene-format.md): a
// glossy dielectric interface (dielectric.h) around a homogeneous scattering interior that
// fills the closed mesh. Light transport inside is a volumetric random walk, as Cycles'
// random-walk SSS with Fresnel-weighted diffuse entry and exit, ended by Russian roulette
// rather than a bounce cap (a cap of 256 loses ~4% of the energy at albedo 0.999):
//   - gloss: the rough dielectric's reflection lobe (Fresnel, GGX), by next-event estimation;
//   - entry: the rest, 1 - F(cos theta_o) (Fresnel at the macro normal), enters with a
//     cosine-distributed direction (a diffusing boundary layer);
//   - free flights t ~ sigma_t exp(-sigma_t t), sigma_t = 1 / mean_free_path (grey); at each
//     scattering the throughput is multiplied by the single-scattering albedo (per RGB
//     channel: exact, since sigma_t is shared by the channels) and the direction drawn from
//     the Henyey-Greenstein phase function;
//   - where a flight reaches the boundary, the walk leaves with probability
//     T = 1 - F_inside(theta) (total internal reflection beyond the critical angle) and
//     otherwise reflects specularly; the light that leaves is spread as a Lambertian,
//     so next-event estimation at that vertex weighs each lamp by T cos(theta_l) / pi. This
//     is what lets point lamps light the interior with little noise (a next-event estimate
//     through the exact rough transmission lobe gave fireflies at alpha = 0.08: docs/decisions.md).
// Energy: with albedo 1 every walk leaves with its throughput, so a lit object returns
// F + (1 - F) = 1 of the light (tested), up to the gloss lobe's microfacet loss.
// Why not a BSSRDF: a diffusion or photon-beam profile assumes a semi-infinite flat medium,
// wrong on the thin and curved parts where translucency shows (docs/decisions.md).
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

  RoughDielectric interface() const { return {ior, roughness}; }  // the gloss lobe
  static PlasticMedium from_json(const nlohmann::json& j, const std::string& source);
  nlohmann::json to_json() const;
};

// Henyey-Greenstein phase function: density over the sphere of the cosine between the
// propagation direction and the scattered one, and its sampling (pbrt-v4 convention:
// g > 0 scatters forward).
double hg_phase(double cos_theta, double g);
Vec3 sample_hg(const Vec3& forward, double g, double u1, double u2);

// Probability that a flight reaching the boundary from inside at cos_theta (> 0, to the
// outward normal) leaves: 1 - F (0 beyond the critical angle).
inline double exit_probability(double cos_theta, double ior) { return 1.0 - fresnel_dielectric(-cos_theta, ior); }
// A cosine-distributed direction around `axis` (entry into the medium: axis = -normal).
Vec3 cosine_direction(const Vec3& axis, double u1, double u2);

struct WalkResult {
  enum class End { Exited, Absorbed, Lost, Truncated } end = End::Absorbed;
  Vec3 beta{0.0};    // throughput of the path that left the medium (Exited)
  Vec3 point{0.0};   // where it left
  Vec3 normal{0.0};  // the outward shading normal there (the exit is Lambertian about it)
  int scatterings = 0;
  int boundary_hits = 0;
};

// The walk from just inside the boundary at `org`, travelling along `dir` with throughput
// `beta`. `hit(org, dir)` returns the closest boundary hit as std::optional<{SurfacePoint,
// distance}>; `boundary(sp, outward_frame, beta, T)` is called at every boundary vertex with
// the probability T that the walk leaves there (next-event estimation: the lamp at
// direction l contributes beta T cos(l) / pi E); `offset` is the ray-origin offset.
// Deterministic given `rng`.
template <class HitFn, class BoundaryFn>
WalkResult random_walk(const PlasticMedium& m, Vec3 org, Vec3 dir, Vec3 beta, Rng& rng, HitFn&& hit,
                       BoundaryFn&& boundary, double offset) {
  const double sigma_t = 1.0 / m.mean_free_path;
  const Vec3 beta0 = glm::max(beta, Vec3(1e-300));
  WalkResult r;
  for (int events = 0; events < m.max_events; ++events) {
    auto h = hit(org, dir);
    if (!h) {  // an open mesh, or a ray slipping between triangles (Embree is not watertight)
      r.end = WalkResult::End::Lost;
      return r;
    }
    const auto& [sp, dist] = *h;
    const double t = -std::log(1.0 - rng.uniform()) / sigma_t;
    // A scattering point closer to the boundary than the ray offset is taken as reaching
    // it: a ray from within float precision of the surface could miss it and escape.
    if (t < dist - offset) {
      org += t * dir;
      beta *= m.albedo;
      ++r.scatterings;
      if (r.scatterings >= m.rr_start) {
        // Relative to the throughput the walk started with: a dim entry is not a reason to
        // stop (with albedo 1 the walk is never cut).
        const Vec3 rel = beta / beta0;
        const double q = std::min(1.0, std::max({rel.x, rel.y, rel.z}));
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
    const double cos_theta = std::abs(glm::dot(dir, out.n));
    const double T = exit_probability(cos_theta, m.ior);
    boundary(sp, out, beta, T);
    if (rng.uniform() < T) {
      r.end = WalkResult::End::Exited;
      r.beta = beta;
      r.point = sp.p;
      r.normal = out.n;
      return r;
    }
    // Specular internal reflection about the shading normal, or about the geometric one
    // where the two disagree so much that the former would leave (sp.ng faces inwards).
    Vec3 reflected = dir - 2.0 * glm::dot(dir, out.n) * out.n;
    if (glm::dot(reflected, sp.ng) <= 0) reflected = dir - 2.0 * glm::dot(dir, sp.ng) * sp.ng;
    org = sp.p + sp.ng * offset;
    dir = reflected;
  }
  r.end = WalkResult::End::Truncated;
  return r;
}

}  // namespace cider
