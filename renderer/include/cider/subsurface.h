#pragma once
// Subsurface-scattering plastic (glTF extension "CIDER_plastic", docs/scene-format.md): a
// rough dielectric interface (dielectric.h) around a homogeneous scattering interior that
// fills the closed mesh. Light transport inside is a volumetric random walk ended by Russian
// roulette rather than a bounce cap (a cap of 256 loses ~4% of the energy at albedo 0.999):
//   - gloss: the interface's reflection lobe (Fresnel, GGX), by next-event estimation;
//   - free flights t ~ sigma_t exp(-sigma_t t), sigma_t = 1 / mean_free_path (grey); at each
//     scattering the throughput is multiplied by the single-scattering albedo (per RGB
//     channel: exact, since sigma_t is shared by the channels) and the direction drawn from
//     the Henyey-Greenstein phase function.
// Two models of the boundary (PlasticMedium::Boundary, docs/decisions.md):
//   - refract (default): the camera's light enters through the rough dielectric's
//     transmission (GGX, pbrt-v4's conventions), a flight reaching the boundary samples the
//     interface from inside (reflection, total internal reflection, or leaving), and a lamp
//     lights the interior through the same transmission by two estimators, combined by
//     multiple importance sampling (balance heuristic): next-event estimation at each
//     boundary vertex (the walk's arrival direction, which rarely lies in a narrow lobe),
//     and from each scattering vertex a connection guided through the lobe
//     (GuidedConnection: a microfacet sampled for the lamp's direction, refracted, traced);
//   - diffuse: Cycles-style, the light enters with a cosine-distributed direction weighted
//     by 1 - F(theta_o) at the macro normal, and leaves as a Lambertian weighted by the
//     Fresnel transmission from inside (total internal reflection is specular).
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
  double roughness = 0.1;        // GGX alpha of the interface, [0, 1]; 0 = smooth (diffuse boundary only)
  enum class Boundary { refract, diffuse } boundary = Boundary::refract;
  int rr_start = 16;             // Russian roulette from this scattering event on
  int max_events = 1000000;      // safety stop (counted, never reached in practice)

  RoughDielectric interface() const { return {ior, roughness}; }  // the boundary
  static PlasticMedium from_json(const nlohmann::json& j, const std::string& source);
  nlohmann::json to_json() const;
};

// Henyey-Greenstein phase function: density over the sphere of the cosine between the
// propagation direction and the scattered one, and its sampling (pbrt-v4 convention:
// g > 0 scatters forward).
double hg_phase(double cos_theta, double g);
Vec3 sample_hg(const Vec3& forward, double g, double u1, double u2);

// Roughness below which the refracting boundary is refused: a delta interface cannot be
// reached from a point lamp by either estimator.
constexpr double kMinRefractingRoughness = 1e-3;

// The guided connection from a scattering vertex v to a point lamp through the interface:
// the boundary near v is taken as the plane through `anchor` with outward normal `normal`
// (at() makes it the walk's last boundary vertex; the integrator moves it to the boundary
// point above v); a microfacet of that plane is sampled from the visible
// normals of the lamp's direction, the lamp's direction refracted through it, and the ray
// from v against that refracted light traced to the real boundary, where the real
// interface is evaluated (so the plane only shapes the density). It is tried with
// probability q = min(1, exp(-sigma_t depth)) below the plane, the most light that can
// reach v through it: deep vertices rarely pay for a ray.
struct GuidedConnection {
  Vec3 anchor{0.0}, normal{0.0, 0.0, 1.0};
  double q = 0;
  static GuidedConnection at(const Vec3& v, const Vec3& anchor, const Vec3& normal, double sigma_t) {
    const double depth = std::max(0.0, glm::dot(anchor - v, normal));
    return {anchor, normal, std::min(1.0, std::exp(-sigma_t * depth))};
  }
  // The direction w from v (world, towards the boundary) for the lamp at `lamp` and pdf(w),
  // or nullopt.
  struct Sample {
    Vec3 w;
    double pdf;
  };
  std::optional<Sample> sample(const RoughDielectric& d, const Vec3& v, const Vec3& lamp, double u1, double u2) const;
  // q times the solid-angle density of sample() at w.
  double pdf(const RoughDielectric& d, const Vec3& v, const Vec3& lamp, const Vec3& w) const;
};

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

// A scattering event: the throughput times the albedo, then, from the rr_start-th event on,
// Russian roulette relative to the throughput the walk started with (a dim entry is not a
// reason to stop; with albedo 1 the walk is never cut). False: absorbed.
inline bool scatter_survives(const PlasticMedium& m, Vec3& beta, const Vec3& beta0, int scatterings, Rng& rng) {
  beta *= m.albedo;
  if (scatterings < m.rr_start) return true;
  const Vec3 rel = beta / beta0;
  const double q = std::min(1.0, std::max({rel.x, rel.y, rel.z}));
  if (!(rng.uniform() < q)) return false;
  beta /= q;
  return true;
}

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
      if (!scatter_survives(m, beta, beta0, ++r.scatterings, rng)) {
        r.end = WalkResult::End::Absorbed;
        return r;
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

// The last scattering vertex before a flight, for the boundary's MIS weight against the
// guided connection: where it was, the direction the walk travelled into it, its
// connection's plane and q.
struct ScatterVertex {
  Vec3 p{0.0}, dir_in{0.0};
  GuidedConnection guide;
};

// The walk with the refracting boundary, from just inside it at `org` along `dir` with
// throughput `beta`; `anchor`, `normal`: the entry point and its outward shading normal.
// Callbacks (the integrator estimates the lamps in them):
//   scatter(const ScatterVertex& v, const Vec3& beta)    at each scattering vertex (beta after
//                                                          its albedo), before the next direction;
//   boundary(sp, outward_frame, wo_inside, beta, const ScatterVertex* from, double dist)
//                                                          at each boundary vertex, arriving from
//                                                          `from` (null after the entry or an
//                                                          internal reflection) over `dist`.
// A flight that reaches the boundary samples the interface from inside: reflected (Fresnel,
// total internal reflection) it goes on, transmitted it leaves. Deterministic given `rng`.
template <class HitFn, class ScatterFn, class BoundaryFn>
WalkResult refracting_walk(const PlasticMedium& m, Vec3 org, Vec3 dir, Vec3 beta, Vec3 anchor, Vec3 normal, Rng& rng,
                           HitFn&& hit, ScatterFn&& scatter, BoundaryFn&& boundary, double offset) {
  const double sigma_t = 1.0 / m.mean_free_path;
  const RoughDielectric interface = m.interface();
  const Vec3 beta0 = glm::max(beta, Vec3(1e-300));
  WalkResult r;
  ScatterVertex last;
  bool from_scatter = false;
  for (int events = 0; events < m.max_events; ++events) {
    auto h = hit(org, dir);
    if (!h) {
      r.end = WalkResult::End::Lost;
      return r;
    }
    const auto& [sp, dist] = *h;
    const double t = -std::log(1.0 - rng.uniform()) / sigma_t;
    if (t < dist - offset) {
      last.dir_in = dir;
      org += t * dir;
      if (!scatter_survives(m, beta, beta0, ++r.scatterings, rng)) {
        r.end = WalkResult::End::Absorbed;
        return r;
      }
      last.p = org;
      last.guide = GuidedConnection::at(org, anchor, normal, sigma_t);
      scatter(static_cast<const ScatterVertex&>(last), static_cast<const Vec3&>(beta));
      const double u1 = rng.uniform(), u2 = rng.uniform();
      dir = sample_hg(dir, m.anisotropy, u1, u2);
      from_scatter = true;
      continue;
    }
    ++r.boundary_hits;
    const Frame out = Frame::from_normal_tangent(-sp.shading.n, sp.shading.t);
    const Vec3 wo = out.to_local(-dir);
    boundary(sp, out, wo, static_cast<const Vec3&>(beta), from_scatter ? &last : nullptr, dist);
    const double uc = rng.uniform(), u1 = rng.uniform(), u2 = rng.uniform();
    const auto s = wo.z < 0 ? interface.sample(wo, uc, u1, u2) : std::nullopt;
    if (!s) {  // lost between the microfacets (the single-scattering GGX model's energy loss)
      r.end = WalkResult::End::Absorbed;
      return r;
    }
    beta *= s->weight();
    const Vec3 next = out.to_world(s->wi);
    if (!s->reflected) {
      r.end = WalkResult::End::Exited;
      r.beta = beta;
      r.point = sp.p;
      r.normal = out.n;
      return r;
    }
    if (glm::dot(next, sp.ng) <= 0) {  // reflected about a shading normal into the facet
      r.end = WalkResult::End::Absorbed;
      return r;
    }
    org = sp.p + sp.ng * offset;
    dir = next;
    anchor = sp.p;
    normal = out.n;
    from_scatter = false;
  }
  r.end = WalkResult::End::Truncated;
  return r;
}

}  // namespace cider
