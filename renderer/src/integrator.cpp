#include "cider/integrator.h"

#include <pmmintrin.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <xmmintrin.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <numbers>

#include "cider/rng.h"
#include "cider/subsurface.h"
#include "embree_ray.h"
#include "shading_kernels.h"

namespace cider {

CameraSample camera_sample(uint64_t pixel_prefix, int s, int spp) {
  const int strata = static_cast<int>(std::lround(std::sqrt(double(spp))));
  CameraSample cs;
  cs.prefix = hash_ids_extend(pixel_prefix, uint64_t(s));
  Rng rng(hash_ids_extend(cs.prefix, 0));  // the camera sample's stream, k = 0
  cs.jx = rng.uniform();
  cs.jy = rng.uniform();
  if (strata * strata == spp) {
    cs.jx = ((s % strata) + cs.jx) / strata;
    cs.jy = ((s / strata) + cs.jy) / strata;
  }
  return cs;
}
namespace {

constexpr double kPi = std::numbers::pi;
constexpr float kInf = std::numeric_limits<float>::infinity();

// Denormals make Embree's traversal and our lobe tails slow; flush them in every worker.
void set_flush_to_zero() {
  _MM_SET_FLUSH_ZERO_MODE(_MM_FLUSH_ZERO_ON);
  _MM_SET_DENORMALS_ZERO_MODE(_MM_DENORMALS_ZERO_ON);
}

double power_heuristic(double a, double b) {
  double a2 = a * a, b2 = b * b;
  return a2 + b2 > 0 ? a2 / (a2 + b2) : 0.0;
}

double max_component(const Vec3& v) { return std::max({v.x, v.y, v.z}); }

// Ray caster that counts (and optionally records) every ray it casts.
class Tracer {
 public:
  Tracer(const Scene& s, std::vector<RecordedRay>* log) : scene_(s), log_(log) { rtcInitIntersectContext(&ctx_); }

  // Closest hit into `rh` (rh.ray.tfar is its distance); false on a miss.
  bool intersect(const Vec3& org, const Vec3& dir, RTCRayHit& rh) {
    rh = ray_hit(org, dir);
    if (log_) log_->push_back(record(rh.ray, false, true));
    rtcIntersect1(scene_.embree(), &ctx_, &rh);
    return rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
  }
  bool occluded(const Vec3& org, const Vec3& dir, float tfar) {
    RTCRay r = make_ray(org, dir, tfar);
    if (log_) log_->push_back(record(r, true, true));
    rtcOccluded1(scene_.embree(), &ctx_, &r);
    return r.tfar < 0;
  }
  // Streams of rays, each ray's answer as one call would give it (an occluded ray's tfar < 0;
  // a missed ray's geomID invalid). Embree traverses a stream in packets: bench render's
  // replays measure this renderer's rays at about 1.7x the rate of one call per ray.
  void occluded(std::span<RTCRay> rays) {
    if (rays.empty()) return;
    if (log_)
      for (const RTCRay& r : rays) log_->push_back(record(r, true, &r == rays.data()));
    rtcOccluded1M(scene_.embree(), &ctx_, rays.data(), unsigned(rays.size()), sizeof(RTCRay));
  }
  void intersect(std::span<RTCRayHit> rays) {
    if (rays.empty()) return;
    if (log_)
      for (const RTCRayHit& r : rays) log_->push_back(record(r.ray, false, &r == rays.data()));
    rtcIntersect1M(scene_.embree(), &ctx_, rays.data(), unsigned(rays.size()), sizeof(RTCRayHit));
  }
  static RTCRayHit ray_hit(const Vec3& org, const Vec3& dir) {
    RTCRayHit rh;
    rh.ray = make_ray(org, dir, kInf);
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    return rh;
  }

 private:
  static RecordedRay record(const RTCRay& r, bool occ, bool stream_start) {
    return {{r.org_x, r.org_y, r.org_z}, {r.dir_x, r.dir_y, r.dir_z}, r.tnear, r.tfar, occ, stream_start};
  }
  const Scene& scene_;
  std::vector<RecordedRay>* log_;
  RTCIntersectContext ctx_;
};

// A path vertex with everything that does not depend on the lamp precomputed, so that
// shading one primary hit under many lamps repeats only the lamp-dependent work.
struct Vertex {
  SurfacePoint sp;
  Reflectance brdf;
  Vec3 wo_world;  // towards the previous vertex
  Vec3 wo;        // the same in the shading frame
  // A Lafortune BRDF's lamp-independent parts (for the vectorised kernel and sampling);
  // the microfacet family evaluates directly.
  Lafortune::LobeAxes axes;
  Lafortune::Strategy strategy;  // BRDF sampling, which depends on wo only
  const PlasticMedium* plastic = nullptr;  // shaded by the subsurface walk instead of brdf

  // The surface point and the scene's own material: what every reflectance shares. Set in
  // place (a Vertex is about 1 KB).
  void set_hit(const Scene& scene, const RTCRayHit& rh, const Vec3& dir) {
    sp = scene.surface_point(rh.hit.geomID, rh.hit.primID, rh.hit.u, rh.hit.v, dir);
    brdf = sp.material->at(sp.uv);
    wo_world = -dir;
  }
  // The reflectance (the scene's, or an override's) and what depends on it; `sampling`: also
  // prepare BRDF sampling (not needed for point lamps with direct light only).
  void shade(const ReflectanceOverride* ov, bool sampling) {
    // An override replaces the reflectance, plastic included (eval re-renders fitted maps).
    plastic = sp.material->plastic && !ov ? &*sp.material->plastic : nullptr;
    if (ov) ov->shade(sp, brdf, sp.shading);
    wo = sp.shading.to_local(wo_world);
    if (!lafortune()) return;
    axes = brdf.lafortune.axes(wo);
    if (sampling) strategy = brdf.lafortune.strategy(wo);
  }
  bool lafortune() const { return brdf.family == Family::Lafortune; }
  Vec3 f(const Vec3& wi) const { return lafortune() ? brdf.lafortune.eval(wi, wo, axes) : brdf.eval(wi, wo); }
  double pdf(const Vec3& wi) const { return lafortune() ? brdf.lafortune.pdf(strategy, wi) : brdf.pdf(wo, wi); }
  std::optional<BrdfSample> sample(double us, double u1, double u2) const {
    return lafortune() ? brdf.lafortune.sample(strategy, wo, us, u1, u2) : brdf.sample(wo, us, u1, u2);
  }
};

// Lamp sphere seen from p: cone half-angle and the solid-angle pdf of uniform cone sampling.
struct LampCone {
  bool valid = false;
  Vec3 axis;
  double dist = 0, cos_max = 1, one_minus_cos = 0, pdf = 0;
};
LampCone lamp_cone(const Lamp& lamp, const Vec3& p) {
  LampCone c;
  Vec3 d = lamp.position - p;
  double dist2 = glm::dot(d, d);
  double r2 = lamp.radius * lamp.radius;
  if (!(dist2 > r2)) return c;  // inside the lamp: no defined direction
  c.dist = std::sqrt(dist2);
  c.axis = d / c.dist;
  double sin2 = r2 / dist2;
  c.cos_max = std::sqrt(1.0 - sin2);
  c.one_minus_cos = sin2 / (1.0 + c.cos_max);  // 1 - cos without cancellation
  c.pdf = 1.0 / (2.0 * kPi * c.one_minus_cos);
  c.valid = true;
  return c;
}

// A sphere lamp's uniform radiance, I / (pi r^2).
double sphere_radiance(const Lamp& lamp) { return lamp.intensity / (kPi * lamp.radius * lamp.radius); }

// A direction towards the lamp from p: for a point lamp the lamp itself (intensity / d^2),
// for a sphere a uniform direction in the cone it subtends (radiance / pdf). False when p
// is inside the lamp. `rng` may be null for a point lamp (it draws nothing).
template <class Stream>
bool lamp_sample(const Lamp& lamp, const Vec3& p, Stream* rng, Vec3& wi_world, double& emitted_over_pdf,
                 double& dist_limit, double* cone_pdf = nullptr) {
  if (lamp.radius <= 0) {
    const Vec3 d = lamp.position - p;
    const double dist2 = glm::dot(d, d);
    if (!(dist2 > 0)) return false;
    const double dist = std::sqrt(dist2);
    wi_world = d / dist;
    emitted_over_pdf = lamp.intensity / dist2;
    dist_limit = dist;
    return true;
  }
  const double u1 = rng->uniform(), u2 = rng->uniform();
  const LampCone c = lamp_cone(lamp, p);
  if (!c.valid) return false;
  const double cos_t = 1.0 - u1 * c.one_minus_cos;
  const double sin_t = std::sqrt(std::max(0.0, u1 * c.one_minus_cos * (1.0 + cos_t)));
  const double phi = 2.0 * kPi * u2;
  wi_world = Frame::from_normal(c.axis).to_world({sin_t * std::cos(phi), sin_t * std::sin(phi), cos_t});
  dist_limit = c.dist * cos_t - std::sqrt(std::max(0.0, lamp.radius * lamp.radius - c.dist * c.dist * sin_t * sin_t));
  emitted_over_pdf = sphere_radiance(lamp) / c.pdf;
  if (cone_pdf) *cone_pdf = c.pdf;
  return true;
}

class PathShader {
 public:
  PathShader(const Scene& s, const RenderSettings& rs, const ReflectanceOverride* ov, Tracer& tr, RayCounts& rc)
      : scene_(s), rs_(rs), override_(ov), tracer_(tr), rays_(rc) {}

  Vec3 origin_toward(const SurfacePoint& sp, const Vec3& dir) const {
    double side = glm::dot(sp.ng, dir) >= 0 ? 1.0 : -1.0;
    return sp.p + sp.ng * (side * scene_.ray_epsilon());
  }

  // Next-event estimate at p towards `lamp`: f(wi, cone_pdf) is the BSDF (times any MIS
  // weight) at the local direction wi of `frame` (z out; cone_pdf the lamp sampling density,
  // 0 for a point lamp). The lamp counts above `horizon`; the shadow ray leaves from
  // `shadow_origin`, pushed off along the geometric normal `ng_out` (SurfacePoint). `rng` may
  // be null for a point lamp (nothing is random then).
  template <class Stream, class F>
  Vec3 direct_at(const Vec3& p, const Vec3& shadow_origin, const Frame& frame, const Vec3& ng_out, const Vec3& horizon,
                 const Lamp& lamp, Stream* rng, F&& f) {
    Vec3 wi_world;
    double emitted_over_pdf, dist_limit, cone_pdf = 0;
    if (!lamp_sample(lamp, p, rng, wi_world, emitted_over_pdf, dist_limit, &cone_pdf)) return Vec3(0.0);
    if (glm::dot(wi_world, horizon) <= 0) return Vec3(0.0);
    const Vec3 wi = frame.to_local(wi_world);
    if (!(wi.z > 0)) return Vec3(0.0);
    const Vec3 value = f(wi, cone_pdf);
    if (max_component(value) <= 0) return Vec3(0.0);
    ++rays_.shadow;
    const float tfar = float((dist_limit - scene_.ray_epsilon()) * (1.0 - 1e-6));
    if (tracer_.occluded(shadow_origin + ng_out * scene_.ray_epsilon(), wi_world, tfar)) return Vec3(0.0);
    return value * (wi.z * emitted_over_pdf);
  }
  template <class Stream, class F>
  Vec3 direct_at(const SurfacePoint& sp, const Lamp& lamp, Stream* rng, F&& f) {
    return direct_at(sp.p, sp.shadow_origin, sp.shading, sp.ng, sp.horizon, lamp, rng, std::forward<F>(f));
  }

  // The lamp's direct contribution at v, MIS-weighted when the lamp has area (so that the
  // BRDF-sampled hits of the lamp add the complementary weight).
  template <class Stream = Rng>
  Vec3 direct(const Vertex& v, const Lamp& lamp, Stream* rng) {
    return direct_at(v.sp, lamp, rng, [&](const Vec3& wi, double cone_pdf) {
      Vec3 f = v.f(wi);
      if (lamp.radius > 0) f *= power_heuristic(cone_pdf, v.pdf(wi));
      return f;
    });
  }

  // The plastic at a primary hit, under every lamp at once (out[l]): the gloss lobe by
  // next-event estimation, then one random walk through the interior whose vertices
  // estimate every lamp (subsurface.h). Area lamps reach the interior by next-event
  // estimation at the boundary only (no MIS: the walk's exits never look for emitters).
  template <class Key>
  void subsurface(const Vertex& v, std::span<const Lamp> lamps, Key&& rng_key, Vec3* out) {
    const PlasticMedium& m = *v.plastic;
    const RoughDielectric interface = m.interface();
    for (size_t l = 0; l < lamps.size(); ++l) out[l] = Vec3(0.0);
    if (!(v.wo.z > 0)) return;  // seen from below the shading horizon
    Rng rng(rng_key());
    const SurfacePoint& sp = v.sp;
    for (size_t l = 0; l < lamps.size(); ++l)
      out[l] += direct_at(sp, lamps[l], &rng, [&](const Vec3& wi, double) { return Vec3(interface.eval(v.wo, wi)); });
    const double eps = scene_.ray_epsilon();
    auto hit = [&](const Vec3& org, const Vec3& d) -> std::optional<std::pair<SurfacePoint, double>> {
      RTCRayHit rh;
      ++rays_.subsurface;
      if (!tracer_.intersect(org, d, rh)) return std::nullopt;
      return std::make_pair(scene_.surface_point(rh.hit.geomID, rh.hit.primID, rh.hit.u, rh.hit.v, d),
                            double(rh.ray.tfar));
    };
    // A lamp seen from a boundary vertex b through the interface, from inside at wo_in:
    // f cos E, unoccluded outside.
    auto through = [&](const SurfacePoint& b, const Frame& outward, const Vec3& wo_in, const Lamp& lamp, Rng* r) {
      return direct_at(b.p, b.p, outward, -b.ng, -b.ng, lamp, r,
                       [&](const Vec3& wi, double) { return Vec3(interface.eval(wo_in, wi)); });
    };
    WalkResult w;
    ++rays_.walks;
    if (m.boundary == PlasticMedium::Boundary::diffuse) {
      const double entering = 1.0 - fresnel_dielectric(v.wo.z, m.ior);
      const double u1 = rng.uniform(), u2 = rng.uniform();
      const Vec3 dir = cosine_direction(-sp.shading.n, u1, u2);
      if (glm::dot(dir, sp.ng) >= 0) return;
      auto boundary = [&](const SurfacePoint& b, const Frame& outward, const Vec3& beta, double T) {
        if (!(T > 0)) return;
        for (size_t l = 0; l < lamps.size(); ++l)
          out[l] += beta * direct_at(b.p, b.p, outward, -b.ng, -b.ng, lamps[l], &rng,
                                     [&](const Vec3&, double) { return Vec3(T / kPi); });
      };
      w = random_walk(m, sp.p - sp.ng * eps, dir, Vec3(entering), rng, hit, boundary, eps);
    } else {
      const double u1 = rng.uniform(), u2 = rng.uniform();
      const auto entry = interface.sample_transmission(v.wo, u1, u2);
      if (!entry) return;
      const Vec3 dir = sp.shading.to_world(entry->wi);
      if (glm::dot(dir, sp.ng) >= 0) return;
      const double sigma_t = 1.0 / m.mean_free_path;
      // A path through scattering vertex sv, a flight along w of length dist to boundary
      // vertex b, and the lamp: the boundary's estimator finds it with density pA (phase
      // function x the flight's probability), the guided connection with pB; each returns
      // its estimate weighted by the balance heuristic, which for both is beta c pA / (pA + pB).
      auto density_a = [&](const ScatterVertex& sv, const Vec3& w, double dist) {
        return hg_phase(glm::dot(sv.dir_in, w), m.anisotropy) * std::exp(-sigma_t * dist);
      };
      // The plane the guided connections from the last scattering vertex assume: where the
      // line from it along the walk's last boundary normal meets the boundary (one ray per
      // vertex, traced when either estimator needs it; no random numbers), else that last
      // boundary vertex's plane. It follows a curved surface, on which the entry's plane
      // misses the lobe the boundary estimator then finds alone (a ray per lamp towards it
      // followed it better but cost twice as much for the same noise: CHANGELOG.md).
      bool probed = false;
      GuidedConnection guide;
      auto guide_for = [&](const ScatterVertex& sv) -> const GuidedConnection& {
        if (!probed) {
          probed = true;
          guide = sv.guide;
          if (const auto h = hit(sv.p, sv.guide.normal)) guide = {h->first.p, -h->first.shading.n, sv.guide.q};
        }
        return guide;
      };
      auto scatter = [&](const ScatterVertex& sv, const Vec3& beta) {
        probed = false;  // a new last scattering vertex
        if (!(sv.guide.q > 0) || !(rng.uniform() < sv.guide.q)) return;
        const GuidedConnection& plane = guide_for(sv);
        for (size_t l = 0; l < lamps.size(); ++l) {
          const Lamp& lamp = lamps[l];
          if (lamp.radius > 0) continue;
          const double g1 = rng.uniform(), g2 = rng.uniform();
          const auto guided = plane.sample(interface, sv.p, lamp.position, g1, g2);
          if (!guided || !(guided->pdf > 0)) continue;
          const Vec3& dw = guided->w;
          const double pb = guided->pdf;
          const auto h = hit(sv.p, dw);
          if (!h) continue;
          const auto& [b, dist] = *h;
          const Frame outward = Frame::from_normal_tangent(-b.shading.n, b.shading.t);
          const Vec3 c = through(b, outward, outward.to_local(-dw), lamp, nullptr);
          if (max_component(c) <= 0) continue;
          const double pa = density_a(sv, dw, dist);
          out[l] += beta * c * (pa / (pa + pb));
        }
      };
      auto boundary = [&](const SurfacePoint& b, const Frame& outward, const Vec3& wo_in, const Vec3& beta,
                          const ScatterVertex* from, double dist) {
        const Vec3 flight = -outward.to_world(wo_in);
        for (size_t l = 0; l < lamps.size(); ++l) {
          const Vec3 c = through(b, outward, wo_in, lamps[l], &rng);
          if (max_component(c) <= 0) continue;
          double weight = 1;
          if (from && lamps[l].radius <= 0) {
            const double pa = density_a(*from, flight, dist);
            const double pb = from->guide.q > 0 ? guide_for(*from).pdf(interface, from->p, lamps[l].position, flight) : 0.0;
            weight = pa + pb > 0 ? pa / (pa + pb) : 1.0;  // pa underflows only past ~700 free paths
          }
          out[l] += beta * c * weight;
        }
      };
      w = refracting_walk(m, sp.p - sp.ng * eps, dir, Vec3(entry->weight()), sp.p, sp.shading.n, rng, hit, scatter,
                          boundary, eps);
    }
    if (w.end == WalkResult::End::Lost) ++rays_.walks_lost;
    if (w.end == WalkResult::End::Truncated) ++rays_.walks_truncated;
  }

 private:
  const Scene& scene_;
  const RenderSettings& rs_;
  const ReflectanceOverride* override_;
  Tracer& tracer_;
  RayCounts& rays_;
};

// A tile's paths (one per primary hit sample, serving every lamp at once), advanced one depth
// at a time over all of them, so that each lamp's next-event estimates at one depth are one
// long vectorised loop (kernels::direct_sphere_lamp). The directions sampled at a vertex
// depend on the vertex only (the path's stream), so the material is evaluated once per
// vertex; each lamp's estimates draw from the (path, lamp) stream, so a lamp's image does
// not depend on which other lamps are rendered with it. Each image holds one lamp: lamp j's
// estimate on a path ends where a sampled ray hits lamp j (its emission, MIS-weighted), the
// others' go on.
class PathWave {
 public:
  struct Scratch {
    // Per path.
    std::vector<const Vertex*> vertex;  // at this depth
    std::vector<Vec3> beta;
    std::vector<Rng> rng;               // the sampled directions' stream
    std::vector<uint32_t> carried;      // lamps whose estimate it still carries
    std::vector<uint32_t> carried_area;
    std::vector<uint8_t> ended;         // per lamp and path: its estimate has ended
    std::vector<uint32_t> active, next_active;
    std::vector<Vertex> vertices[2];    // secondary vertices, this depth's and the next's
    // One depth's Lafortune vertices as a kernels::VertexBatch, and the kernel's buffers.
    std::vector<uint32_t> batch_path;
    kernels::VertexColumns columns;
    kernels::SphereLampBuffers estimates;
    // One depth's sampled rays: their paths, origins, directions, distances to the nearest
    // surface (kernels::kNoHit if none) and to a lamp, BRDF pdfs, throughputs, hits.
    std::vector<uint32_t> ray_path;
    std::vector<double> ox, oy, oz, dx, dy, dz, t_surface, t_lamp, pdf;
    std::vector<Vec3> ray_beta;
    std::vector<RTCRayHit> ray_hit;
    // One lamp's shadow rays over a chunk, and the kernel's term of each.
    std::vector<RTCRay> shadow;
    std::vector<uint32_t> shadow_term;
  };

  PathWave(const Scene& s, const RenderSettings& rs, const ReflectanceOverride* ov, PathShader& shader, Tracer& tr,
           RayCounts& rc)
      : scene_(s), rs_(rs), override_(ov), shader_(shader), tracer_(tr), rays_(rc) {}

  // The paths from hits[first[p]] (pixel[p], stream prefix prefix[p]) under lamps[j], j <
  // lamps.size() (lamp_id[j] its index in the view), added to accum[lamp_id[j] * stride + pixel].
  void run(std::span<const Vertex> hits, std::span<const uint32_t> first, std::span<const uint32_t> pixel,
           std::span<const uint64_t> prefix, std::span<const Lamp* const> lamps, std::span<const size_t> lamp_id,
           Vec3* accum, size_t stride, Scratch& w) {
    const size_t P = first.size(), L = lamps.size();
    prefix_ = prefix;
    size_t n_area = 0;
    for (const Lamp* l : lamps) n_area += l->radius > 0;
    w.vertex.resize(P);
    w.beta.assign(P, Vec3(1.0));
    w.rng.clear();
    w.carried.assign(P, uint32_t(L));
    w.carried_area.assign(P, uint32_t(n_area));
    w.ended.assign(L * P, 0);
    w.active.clear();
    for (size_t p = 0; p < P; ++p) {
      w.vertex[p] = &hits[first[p]];
      w.rng.emplace_back(hash_ids_extend(prefix[p], kPathStream));
      w.active.push_back(uint32_t(p));
    }
    auto add = [&](size_t j, uint32_t p, const Vec3& value) { accum[lamp_id[j] * stride + pixel[p]] += value; };
    int next_buffer = 0;
    for (int depth = 1; !w.active.empty(); ++depth) {
      estimate_lamps(depth, lamps, lamp_id, add, w);
      const bool last = depth >= rs_.max_depth;
      sample_rays(last, w);
      hit_lamps(lamps, add, w);
      if (last) break;
      next_vertices(depth, w.vertices[next_buffer], w);
      next_buffer ^= 1;
    }
  }

  // The (path, lamp) streams and the path streams are hash_ids_extend(prefix, k): k = l + 1
  // for lamp l, kPathStream for the sampled directions.
  static constexpr uint64_t kPathStream = uint64_t(1) << 32;

 private:
  static constexpr size_t kChunk = 256;  // a multiple of kernels::kLanes

  static kernels::SphereLamp sphere_lamp(const Lamp& lamp, size_t lamp_id, uint64_t draw) {
    return {lamp.position.x, lamp.position.y, lamp.position.z, lamp.radius * lamp.radius, sphere_radiance(lamp),
            splitmix64(uint64_t(lamp_id + 1)), draw};
  }

  // Every active path's vertex towards every lamp it carries.
  template <class Add>
  void estimate_lamps(int depth, std::span<const Lamp* const> lamps, std::span<const size_t> lamp_id, Add&& add,
                      Scratch& w) {
    const size_t P = w.vertex.size();
    const uint64_t draw = 2 * uint64_t(depth - 1);  // each depth draws two numbers per (path, lamp)
    // Lafortune vertices seen from above go through the kernel; the rest (microfacet) are
    // estimated one by one, and a BRDF seen from below is 0.
    w.batch_path.clear();
    for (uint32_t p : w.active) {
      const Vertex& v = *w.vertex[p];
      if (v.lafortune()) {
        if (v.wo.z > 0) w.batch_path.push_back(p);
        continue;
      }
      for (size_t j = 0; j < lamps.size(); ++j) {
        if (w.ended[j * P + p]) continue;
        SplitMixStream stream{hash_ids_extend(prefix_[p], lamp_id[j] + 1), draw};
        add(j, p, w.beta[p] * shader_.direct(v, *lamps[j], &stream));
      }
    }
    if (w.batch_path.empty()) return;
    const kernels::VertexBatch whole = make_vertex_batch(w);
    // Chunks of the batch, each under every lamp in turn: their buffers stay in cache beside
    // the ray tracer's.
    w.estimates.resize(std::min(whole.count, kChunk));
    const kernels::SphereLampOut out = w.estimates.out();
    const double eps = scene_.ray_epsilon();
    const size_t real = w.batch_path.size();
    bool any_ended = false;
    for (uint32_t p : w.batch_path) any_ended = any_ended || w.carried[p] < lamps.size();
    for (size_t c0 = 0; c0 < whole.count; c0 += kChunk) {
      const kernels::VertexBatch batch = kernels::chunk(whole, c0, std::min(kChunk, whole.count - c0));
      const size_t m = batch.count;
      const uint32_t* path = w.batch_path.data() + c0;
      const size_t m_real = c0 < real ? std::min(m, real - c0) : 0;
      // The skip column: the padding, and the paths whose estimate of the lamp has ended
      // (rare: where a sampled ray hit the lamp); rebuilt only when some estimate has ended.
      uint8_t* skip = w.columns.skip() + c0;
      for (size_t i = 0; i < m; ++i) skip[i] = i >= m_real;
      for (size_t j = 0; j < lamps.size(); ++j) {
        const Lamp& lamp = *lamps[j];
        if (any_ended)
          for (size_t i = 0; i < m_real; ++i) skip[i] = w.ended[j * P + path[i]];
        if (lamp.radius <= 0) {  // a point lamp draws nothing and needs no MIS
          for (size_t i = 0; i < m_real; ++i)
            if (!skip[i])
              add(j, path[i], w.beta[path[i]] * shader_.direct(*w.vertex[path[i]], lamp, static_cast<SplitMixStream*>(nullptr)));
          continue;
        }
        const size_t n_lit = kernels::direct_sphere_lamp(batch, sphere_lamp(lamp, lamp_id[j], draw), out);
        // The lit estimates' shadow rays as one stream, then the unoccluded ones added in order.
        w.shadow.clear();
        w.shadow_term.clear();
        for (size_t t = 0; t < n_lit; ++t) {
          if (!(std::max({out.r[t], out.g[t], out.b[t]}) > 0)) continue;
          const uint32_t i = out.lit[t];
          const SurfacePoint& sp = w.vertex[path[i]]->sp;
          const float tfar = float((out.dist[i] - eps) * (1.0 - 1e-6));
          w.shadow.push_back(make_ray(sp.shadow_origin + sp.ng * eps, {out.dx[i], out.dy[i], out.dz[i]}, tfar));
          w.shadow_term.push_back(uint32_t(t));
        }
        rays_.shadow += w.shadow.size();
        tracer_.occluded(w.shadow);
        for (size_t s = 0; s < w.shadow.size(); ++s) {
          if (w.shadow[s].tfar < 0) continue;
          const size_t t = w.shadow_term[s];
          const uint32_t p = path[out.lit[t]];
          add(j, p, w.beta[p] * Vec3{out.r[t], out.g[t], out.b[t]});
        }
      }
    }
  }

  // The batch's vertices as columns, padded to whole vectors with copies of the last (skipped).
  kernels::VertexBatch make_vertex_batch(Scratch& w) const {
    const size_t real = w.batch_path.size();
    const size_t n = (real + kernels::kLanes - 1) / kernels::kLanes * kernels::kLanes;
    int lobes = 0;
    for (uint32_t p : w.batch_path) lobes = std::max(lobes, w.vertex[p]->brdf.lafortune.lobe_count);
    w.columns.resize(n, lobes);
    for (size_t i = 0; i < n; ++i) {
      const uint32_t p = w.batch_path[std::min(i, real - 1)];
      const Vertex& v = *w.vertex[p];
      w.columns.set(i, v.sp.p, v.sp.horizon, v.sp.shading, v.brdf.lafortune, v.axes, v.strategy, prefix_[p]);
    }
    return w.columns.batch();
  }

  // A BRDF-sampled ray from every active path's vertex; a path that cannot go on (no lamp
  // left for the ray to find at the last depth, a failed sample, a direction below the
  // geometric horizon) ends.
  void sample_rays(bool last, Scratch& w) {
    for (auto* c : {&w.ox, &w.oy, &w.oz, &w.dx, &w.dy, &w.dz, &w.t_surface, &w.pdf}) c->clear();
    w.ray_path.clear();
    w.ray_beta.clear();
    w.ray_hit.clear();
    for (uint32_t p : w.active) {
      if (last && w.carried_area[p] == 0) continue;  // no emission left for a sampled ray to find
      const Vertex& v = *w.vertex[p];
      Rng& rng = w.rng[p];
      const double us = rng.uniform(), u1 = rng.uniform(), u2 = rng.uniform();
      const auto bs = v.sample(us, u1, u2);
      if (!bs) continue;
      const Vec3 wi_world = v.sp.shading.to_world(bs->wi);
      if (glm::dot(wi_world, v.sp.ng) <= 0) continue;
      const Vec3 org = shader_.origin_toward(v.sp, wi_world);
      w.ray_path.push_back(p);
      w.ray_beta.push_back(w.beta[p] * bs->f * (bs->wi.z / bs->pdf));
      w.ray_hit.push_back(Tracer::ray_hit(org, wi_world));
      w.ox.push_back(org.x);
      w.oy.push_back(org.y);
      w.oz.push_back(org.z);
      w.dx.push_back(wi_world.x);
      w.dy.push_back(wi_world.y);
      w.dz.push_back(wi_world.z);
      w.pdf.push_back(bs->pdf);
    }
    rays_.bounce += w.ray_hit.size();
    tracer_.intersect(w.ray_hit);
    for (const RTCRayHit& rh : w.ray_hit)
      w.t_surface.push_back(rh.hit.geomID != RTC_INVALID_GEOMETRY_ID ? double(rh.ray.tfar) : kernels::kNoHit);
  }

  // Where a sampled ray reaches a lamp its path still carries before any surface, that
  // lamp's emission, MIS-weighted against its next-event estimate; its estimate ends there.
  template <class Add>
  void hit_lamps(std::span<const Lamp* const> lamps, Add&& add, Scratch& w) {
    const size_t P = w.vertex.size(), n = w.ray_path.size();
    if (n == 0) return;
    w.t_lamp.resize(n);
    for (size_t j = 0; j < lamps.size(); ++j) {
      const Lamp& lamp = *lamps[j];
      if (lamp.radius <= 0) continue;
      kernels::sphere_lamp_hits(sphere_lamp(lamp, 0, 0), n, w.ox.data(), w.oy.data(), w.oz.data(), w.dx.data(),
                                w.dy.data(), w.dz.data(), w.t_lamp.data());
      for (size_t i = 0; i < n; ++i) {
        const uint32_t p = w.ray_path[i];
        if (!(w.t_lamp[i] < w.t_surface[i]) || w.ended[j * P + p]) continue;  // misses the lamp, or a surface is nearer
        const LampCone cone = lamp_cone(lamp, w.vertex[p]->sp.p);
        const double mis = cone.valid ? power_heuristic(w.pdf[i], cone.pdf) : 1.0;
        add(j, p, w.ray_beta[i] * (sphere_radiance(lamp) * mis));
        w.ended[j * P + p] = 1;
        --w.carried[p];
        --w.carried_area[p];
      }
    }
  }

  // The vertices the sampled rays found, after Russian roulette, into `store`: the next
  // depth's active paths.
  void next_vertices(int depth, std::vector<Vertex>& store, Scratch& w) {
    store.clear();
    store.reserve(w.ray_path.size());  // w.vertex points into it: no reallocation below
    w.next_active.clear();
    for (size_t i = 0; i < w.ray_path.size(); ++i) {
      const uint32_t p = w.ray_path[i];
      if (!(w.t_surface[i] < kernels::kNoHit) || w.carried[p] == 0) continue;
      Vec3 beta = w.ray_beta[i];
      if (depth >= rs_.rr_start_depth) {
        const double q = std::min(1.0, max_component(beta));
        if (w.rng[p].uniform() >= q) continue;
        beta /= q;
      }
      w.beta[p] = beta;
      Vertex& v = store.emplace_back();
      v.set_hit(scene_, w.ray_hit[i], {w.dx[i], w.dy[i], w.dz[i]});
      v.shade(override_, true);
      w.vertex[p] = &v;
      w.next_active.push_back(p);
    }
    std::swap(w.active, w.next_active);
  }

  const Scene& scene_;
  const RenderSettings& rs_;
  const ReflectanceOverride* override_;
  PathShader& shader_;
  Tracer& tracer_;
  RayCounts& rays_;
  std::span<const uint64_t> prefix_;  // per path, run()'s
};

// Lays the hits out as a kernels::HitBatch (columns of `storage`).
kernels::HitBatch make_batch(std::span<const Vertex> hits, std::vector<double>& storage) {
  constexpr int K = kernels::kMaxLobes;
  const size_t n = hits.size();
  kernels::HitBatch b;
  b.count = n;
  for (const Vertex& v : hits)
    if (v.lafortune()) b.lobes = std::max(b.lobes, v.brdf.lafortune.lobe_count);
  // Columns only for the lobes this batch uses (a blended texel map holds up to K).
  const int columns = 18 + 5 * b.lobes;
  storage.resize(size_t(columns) * n);  // every column is written below
  auto col = [&](int c) { return storage.data() + size_t(c) * n; };
  double* c[18 + 5 * K] = {};
  for (int i = 0; i < columns; ++i) c[i] = col(i);
  for (size_t i = 0; i < n; ++i) {
    const Vertex& v = hits[i];
    const Frame& f = v.sp.shading;
    // The BRDF is zero when the viewer is below the shading horizon (shading and geometric
    // normals disagree at silhouettes); a zero horizon makes the kernel skip the hit.
    // Plastic hits are shaded by the subsurface walk, microfacet hits by the path shader,
    // not by this kernel.
    const Lafortune& brdf = v.brdf.lafortune;
    const int lobes = v.lafortune() ? brdf.lobe_count : 0;
    const Vec3 horizon = v.wo.z > 0 && !v.plastic && v.lafortune() ? v.sp.horizon : Vec3(0.0);
    const Vec3 vals[6] = {v.sp.p, horizon, f.t, f.b, f.n, brdf.rho_d / std::numbers::pi};
    for (int a = 0; a < 6; ++a)
      for (int d = 0; d < 3; ++d) c[3 * a + d][i] = vals[a][d];
    for (int k = 0; k < lobes; ++k) {
      c[18 + 5 * k][i] = v.axes.s[k].x;
      c[19 + 5 * k][i] = v.axes.s[k].y;
      c[20 + 5 * k][i] = v.axes.s[k].z;
      c[21 + 5 * k][i] = brdf.lobes[k].n;
      c[22 + 5 * k][i] = v.axes.min_base[k];
    }
    for (int k = lobes; k < b.lobes; ++k) {
      c[18 + 5 * k][i] = c[19 + 5 * k][i] = c[20 + 5 * k][i] = 0.0;  // s = 0: base 0 never exceeds min_base
      c[21 + 5 * k][i] = 1.0;
      c[22 + 5 * k][i] = 1.0;
    }
  }
  b.px = c[0]; b.py = c[1]; b.pz = c[2];
  b.hx = c[3]; b.hy = c[4]; b.hz = c[5];
  b.tx = c[6]; b.ty = c[7]; b.tz = c[8];
  b.bx = c[9]; b.by = c[10]; b.bz = c[11];
  b.nx = c[12]; b.ny = c[13]; b.nz = c[14];
  b.rho_r = c[15]; b.rho_g = c[16]; b.rho_b = c[17];
  for (int k = 0; k < b.lobes; ++k) {
    b.sx[k] = c[18 + 5 * k]; b.sy[k] = c[19 + 5 * k]; b.sz[k] = c[20 + 5 * k];
    b.n[k] = c[21 + 5 * k]; b.min_base[k] = c[22 + 5 * k];
  }
  return b;
}

// Per-thread scratch reused across tiles and views: a tile's primary hits (~0.4 MB) would
// otherwise be a fresh mmap and a round of page faults per tile.
struct TileScratch {
  std::vector<Vertex> hits, hits_base;  // the tile's primary hits, and their copies for several reflectances
  std::vector<int8_t> visible;  // per lamp and hit: shadow ray result shared by the reflectances (-1: not traced)
  std::vector<uint64_t> hit_stream;  // the hit's random streams' prefix: hash_ids of seed, view, pixel, sample
  std::vector<uint32_t> hit_tile_pixel;  // the hit's pixel in the tile (its accumulator)
  std::vector<Vec3> accum;  // per lamp and tile pixel
  std::vector<double> soa, lit;  // the hits as a kernels::HitBatch, and a kernel's output
  std::vector<uint32_t> lit_index;
  std::vector<Vec3> subsurface;  // per plastic hit, per lamp
  std::vector<const Lamp*> path_lamps;  // the lamps shaded by paths, and their indices
  std::vector<size_t> path_lamp_index;
  std::vector<uint32_t> path_first, path_pixel;  // per path: its primary hit, its pixel
  std::vector<uint64_t> path_prefix;
  std::vector<RTCRay> shadow;  // a point lamp's shadow rays, and their hits
  std::vector<uint32_t> shadow_hit;
  std::vector<RTCRayHit> camera_rays, truth_rays;  // a tile's, with each camera ray's direction, pixel, stream
  std::vector<Vec3> camera_dir;
  std::vector<uint32_t> camera_pixel;
  std::vector<uint64_t> camera_prefix;
  PathWave::Scratch wave;
};

struct TileRect {
  int x0, y0, x1, y1;  // [x0, x1) x [y0, y1)
  size_t index(int pixel_x, int pixel_y) const { return size_t(pixel_y - y0) * size_t(x1 - x0) + size_t(pixel_x - x0); }
};

// One view's tiles: what every tile shares (settings, camera, lamps, reflectances, outputs),
// and a tile's work in its stages. Each tile writes only its own pixels.
struct TileRenderer {
  const Scene& scene;
  const RenderSettings& settings;
  const PinholeCamera& cam;
  std::span<const Lamp> lamps;
  uint64_t view_key;
  const std::vector<const ReflectanceOverride*>& overrides;
  std::span<ViewResult* const> outs;  // outs[0] also receives the ground truth layers
  bool scene_has_plastic, needs_sampling;

  void render(const TileRect& r, TileScratch& scratch, Tracer& tracer, RayCounts& rays) const {
    primary_hits(r, scratch, tracer, rays);
    // Shade every primary hit under every lamp, for each reflectance; shadow rays of point
    // lamps are traced once for all reflectances (they depend only on the hit and the lamp).
    if (overrides.size() > 1) scratch.visible.assign(lamps.size() * scratch.hits_base.size(), int8_t(-1));
    for (size_t m = 0; m < overrides.size(); ++m) shade(r, m, scratch, tracer, rays);
  }

  // 1. Camera rays and primary hits, once for all lamps and reflectances; the truth layers
  //    from the pixel-centre rays.
  void primary_hits(const TileRect& r, TileScratch& scratch, Tracer& tracer, RayCounts& rays) const {
    const int W = cam.K.width, spp = settings.spp;
    const Vec3 eye = cam.center();
    GroundTruth& gt = outs[0]->truth;
    scratch.hits_base.clear();
    scratch.hit_tile_pixel.clear();
    scratch.hit_stream.clear();
    // The tile's camera rays and truth rays, each set cast as one stream.
    std::vector<RTCRayHit>& camera_rays = scratch.camera_rays;
    std::vector<RTCRayHit>& truth_rays = scratch.truth_rays;
    std::vector<Vec3>& camera_dir = scratch.camera_dir;
    std::vector<uint32_t>& camera_pixel = scratch.camera_pixel;
    std::vector<uint64_t>& camera_prefix = scratch.camera_prefix;
    for (auto* v : {&camera_rays, &truth_rays}) v->clear();
    camera_dir.clear();
    camera_pixel.clear();
    camera_prefix.clear();
    for (int y = r.y0; y < r.y1; ++y)
      for (int x = r.x0; x < r.x1; ++x) {
        uint64_t pixel = uint64_t(y) * W + x;
        const uint64_t pixel_prefix = hash_ids({settings.seed, view_key, pixel});
        for (int s = 0; s < spp; ++s) {
          const CameraSample cs = camera_sample(pixel_prefix, s, spp);
          const Vec3 dir = cam.ray_direction(x - 0.5 + cs.jx, y - 0.5 + cs.jy);
          camera_rays.push_back(Tracer::ray_hit(eye, dir));
          camera_dir.push_back(dir);
          camera_pixel.push_back(uint32_t(r.index(x, y)));
          camera_prefix.push_back(cs.prefix);
        }
        if (settings.ground_truth) truth_rays.push_back(Tracer::ray_hit(eye, cam.ray_direction(x, y)));
      }
    rays.camera += camera_rays.size();
    rays.ground_truth += truth_rays.size();
    tracer.intersect(camera_rays);
    tracer.intersect(truth_rays);
    for (size_t i = 0; i < camera_rays.size(); ++i) {
      const RTCRayHit& rh = camera_rays[i];
      if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) continue;
      scratch.hits_base.emplace_back().set_hit(scene, rh, camera_dir[i]);
      scratch.hit_tile_pixel.push_back(camera_pixel[i]);
      scratch.hit_stream.push_back(camera_prefix[i]);
    }
    size_t i = 0;
    for (int y = r.y0; y < r.y1 && settings.ground_truth; ++y)
      for (int x = r.x0; x < r.x1; ++x) {
        const RTCRayHit& rh = truth_rays[i++];
        if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) continue;
        const uint64_t pixel = uint64_t(y) * W + x;
        const Vec3 dir = cam.ray_direction(x, y);
        const SurfacePoint sp = scene.surface_point(rh.hit.geomID, rh.hit.primID, rh.hit.u, rh.hit.v, dir);
        gt.z[pixel] = float(cam.depth_z(sp.p));
        gt.distance[pixel] = float(glm::length(sp.p - eye));
        gt.mask[pixel] = 1.f;
        for (int c = 0; c < 3; ++c) {
          gt.position[3 * pixel + c] = float(sp.p[c]);
          gt.normal[3 * pixel + c] = float(sp.shading.n[c]);
        }
        gt.surface_id[pixel] = float(sp.surface_id);
        gt.prim_id[pixel] = float(sp.prim_id);
        gt.uv[2 * pixel] = float(sp.uv.x);
        gt.uv[2 * pixel + 1] = float(sp.uv.y);
      }
    rays.camera_saved += rays.camera * (lamps.size() > 0 ? lamps.size() - 1 : 0);
  }

  // The random stream of hit h for stream `k` (0x55: its subsurface walk; its path's streams
  // are PathWave's).
  uint64_t stream(const TileScratch& scratch, size_t h, uint64_t k) const {
    return hash_ids_extend(scratch.hit_stream[h], k);
  }

  // 2. Reflectance m at every primary hit under every lamp into outs[m]'s images. Direct
  //    light from a point lamp (the default rig) goes through the vectorised kernel, then one
  //    shadow ray per lit hit; everything else (area lamps, indirect bounces, microfacet
  //    hits) through the general path shader; plastic hits through one random walk per hit
  //    that serves every lamp.
  void shade(const TileRect& r, size_t m, TileScratch& scratch, Tracer& tracer, RayCounts& rays) const {
    const size_t n_refl = overrides.size();
    const ReflectanceOverride* override = overrides[m];
    PathShader shader(scene, settings, override, tracer, rays);
    // One reflectance shades the base hits in place; several shade copies.
    if (n_refl > 1) scratch.hits = scratch.hits_base;
    const std::span<Vertex> hits(n_refl == 1 ? scratch.hits_base : scratch.hits);
    bool any_microfacet = false;  // hits the vectorised Lafortune kernel does not shade
    for (Vertex& v : hits) {
      v.shade(override, needs_sampling);
      any_microfacet = any_microfacet || !v.lafortune();
    }
    const bool fast_direct = settings.max_depth <= 1;
    kernels::HitBatch batch;
    if (fast_direct) batch = make_batch(hits, scratch.soa);
    // One accumulator per lamp and tile pixel: the paths add to every lamp's image at once.
    const size_t tile_pixels = size_t(r.x1 - r.x0) * size_t(r.y1 - r.y0);
    std::vector<Vec3>& accum = scratch.accum;
    accum.assign(tile_pixels * lamps.size(), Vec3(0.0));
    std::vector<Vec3>& sss = scratch.subsurface;
    sss.clear();
    if (scene_has_plastic)  // only scenes with a plastic pay for this loop's test
      for (size_t h = 0; h < hits.size(); ++h) {
        if (!hits[h].plastic) continue;
        if (sss.empty()) sss.resize(hits.size() * lamps.size());
        shader.subsurface(hits[h], lamps, [&] { return stream(scratch, h, 0x55u); }, &sss[h * lamps.size()]);
      }
    // Lamps the vectorised kernel does not shade go through one path per hit that serves them all.
    scratch.path_lamps.clear();
    scratch.path_lamp_index.clear();
    for (size_t l = 0; l < lamps.size(); ++l)
      if (!(fast_direct && lamps[l].radius <= 0)) {
        scratch.path_lamps.push_back(&lamps[l]);
        scratch.path_lamp_index.push_back(l);
      }
    if (!scratch.path_lamps.empty()) {
      scratch.path_first.clear();
      scratch.path_pixel.clear();
      scratch.path_prefix.clear();
      for (size_t h = 0; h < hits.size(); ++h) {
        if (hits[h].plastic) continue;  // shaded by its walk above
        scratch.path_first.push_back(uint32_t(h));
        scratch.path_pixel.push_back(scratch.hit_tile_pixel[h]);
        scratch.path_prefix.push_back(scratch.hit_stream[h]);
      }
      PathWave(scene, settings, override, shader, tracer, rays)
          .run(hits, scratch.path_first, scratch.path_pixel, scratch.path_prefix, scratch.path_lamps,
               scratch.path_lamp_index, accum.data(), tile_pixels, scratch.wave);
    }
    for (size_t l = 0; l < lamps.size(); ++l) {
      Vec3* lamp_accum = &accum[l * tile_pixels];
      auto at = [&](size_t h) -> Vec3& { return lamp_accum[scratch.hit_tile_pixel[h]]; };
      const Lamp& lamp = lamps[l];
      if (fast_direct && lamp.radius <= 0) {  // the other lamps were added by the paths above
        point_lamp(batch, hits, l, scratch, tracer, rays, at);
        if (any_microfacet)
          for (size_t h = 0; h < hits.size(); ++h)
            if (!hits[h].lafortune() && !hits[h].plastic) at(h) += shader.direct(hits[h], lamp, static_cast<Rng*>(nullptr));
      }
      if (!sss.empty())
        for (size_t h = 0; h < hits.size(); ++h)
          if (hits[h].plastic) at(h) += sss[h * lamps.size() + l];
      write_pixels(r, lamp_accum, outs[m]->images[l]);
    }
  }

  // Lamp l (a point lamp) at the kernel's hits, with one shadow ray per lit hit (shared by
  // the reflectances through scratch.visible when there are several).
  template <class At>
  void point_lamp(const kernels::HitBatch& batch, std::span<const Vertex> hits, size_t l, TileScratch& scratch,
                  Tracer& tracer, RayCounts& rays, At&& at) const {
    const Lamp& lamp = lamps[l];
    const size_t n = hits.size();
    scratch.lit.resize(13 * n);
    scratch.lit_index.resize(2 * n);
    double* o = scratch.lit.data();
    uint32_t* ix = scratch.lit_index.data();
    kernels::PointLampOut lit{o,         o + n,      o + 2 * n,  o + 3 * n,  o + 4 * n,  o + 5 * n, o + 6 * n,
                              o + 7 * n, ix,         o + 8 * n,  o + 9 * n,  o + 10 * n, o + 11 * n, o + 12 * n,
                              ix + n};
    const size_t lit_count =
        kernels::direct_point_lamp(batch, lamp.position.x, lamp.position.y, lamp.position.z, lamp.intensity, lit);
    // The shadow rays not yet traced for this lamp, as one stream; then the visible hits
    // added in order.
    int8_t* seen = overrides.size() > 1 ? &scratch.visible[l * n] : nullptr;
    std::vector<RTCRay>& shadow = scratch.shadow;
    std::vector<uint32_t>& shadow_hit = scratch.shadow_hit;
    shadow.clear();
    shadow_hit.clear();
    for (size_t j = 0; j < lit_count; ++j) {
      const uint32_t h = lit.lit[j];
      if (seen && seen[h] >= 0) continue;
      const SurfacePoint& sp = hits[h].sp;
      const float tfar = float((lit.dist[h] - scene.ray_epsilon()) * (1.0 - 1e-6));
      shadow.push_back(make_ray(sp.shadow_origin + sp.ng * scene.ray_epsilon(), {lit.dx[h], lit.dy[h], lit.dz[h]}, tfar));
      shadow_hit.push_back(h);
    }
    rays.shadow += shadow.size();
    tracer.occluded(shadow);
    if (seen)
      for (size_t s = 0; s < shadow.size(); ++s) seen[shadow_hit[s]] = shadow[s].tfar < 0 ? 0 : 1;
    size_t s = 0;
    for (size_t j = 0; j < lit_count; ++j) {
      const uint32_t h = lit.lit[j];
      const bool blocked = seen ? seen[h] == 0 : shadow[s++].tfar < 0;
      if (!blocked) at(h) += Vec3{lit.r[j], lit.g[j], lit.b[j]};
    }
  }

  // The tile's pixels of one image: the mean over the pixel's samples.
  void write_pixels(const TileRect& r, const Vec3* accum, Image& img) const {
    const int W = cam.K.width;
    for (int y = r.y0; y < r.y1; ++y)
      for (int x = r.x0; x < r.x1; ++x) {
        Vec3 v = accum[r.index(x, y)] / double(settings.spp);
        size_t i = 3 * (size_t(y) * W + x);
        img.rgb[i] = float(v.x);
        img.rgb[i + 1] = float(v.y);
        img.rgb[i + 2] = float(v.z);
      }
  }
};

}  // namespace

struct Integrator::Scratch {
  tbb::enumerable_thread_specific<TileScratch> pool;
};

Integrator::~Integrator() = default;

RayCounts& RayCounts::operator+=(const RayCounts& o) {
  camera += o.camera;
  shadow += o.shadow;
  bounce += o.bounce;
  ground_truth += o.ground_truth;
  camera_saved += o.camera_saved;
  subsurface += o.subsurface;
  walks += o.walks;
  walks_lost += o.walks_lost;
  walks_truncated += o.walks_truncated;
  return *this;
}

Integrator::Integrator(const Scene& scene, RenderSettings settings, const ReflectanceOverride* override)
    : Integrator(scene, settings, std::vector<const ReflectanceOverride*>{override}) {}

Integrator::Integrator(const Scene& scene, RenderSettings settings, std::vector<const ReflectanceOverride*> overrides)
    : scene_(scene), settings_(settings), overrides_(std::move(overrides)), scratch_(std::make_unique<Scratch>()) {
  if (overrides_.empty()) throw std::invalid_argument("Integrator: no reflectance to render");
  if (overrides_.size() > 1)
    for (const ReflectanceOverride* o : overrides_)
      if (!o) throw std::invalid_argument("Integrator: several reflectances must all be overrides");
  const ReflectanceOverride* override = overrides_[0];
  for (const MaterialField& m : scene.materials()) scene_has_plastic_ = scene_has_plastic_ || (m.plastic && !override);
  if (settings_.spp < 1) settings_.spp = 1;
  if (settings_.max_depth < 1) settings_.max_depth = 1;
  if (settings_.tile_size < 1) settings_.tile_size = 16;
}

ViewResult Integrator::render_view(const PinholeCamera& cam, std::span<const Lamp> lamps, uint64_t view_key,
                                   RayLog* log, const std::function<void(int, int)>& progress) const {
  ViewResult out;
  render_view(cam, lamps, view_key, out, log, progress);
  return out;
}

void Integrator::render_view(const PinholeCamera& cam, std::span<const Lamp> lamps, uint64_t view_key,
                             ViewResult& out, RayLog* log, const std::function<void(int, int)>& progress) const {
  if (overrides_.size() != 1) throw std::invalid_argument("Integrator::render_view: use render_views for several reflectances");
  ViewResult* outs[1] = {&out};
  render_views(cam, lamps, view_key, outs, log, progress);
}

void Integrator::render_views(const PinholeCamera& cam, std::span<const Lamp> lamps, uint64_t view_key,
                              std::span<ViewResult* const> outs, RayLog* log,
                              const std::function<void(int, int)>& progress) const {
  if (outs.size() != overrides_.size()) throw std::invalid_argument("Integrator::render_views: one result per reflectance");
  const int W = cam.K.width, H = cam.K.height, T = settings_.tile_size;
  const int tiles_x = (W + T - 1) / T, tiles_y = (H + T - 1) / T, n_tiles = tiles_x * tiles_y;
  // Every pixel of every image is written below, so reused images need no clearing.
  for (ViewResult* o : outs) {
    o->images.resize(lamps.size());
    for (Image& img : o->images) {
      img.width = W;
      img.height = H;
      img.rgb.resize(size_t(W) * H * 3);
    }
    o->rays = RayCounts{};
  }
  ViewResult& out = *outs[0];  // rays and ground truth (traced once for every reflectance)
  GroundTruth& gt = out.truth;
  gt.width = W;
  gt.height = H;
  size_t np = size_t(W) * H;
  gt.z.assign(np, 0.f); gt.distance.assign(np, 0.f); gt.mask.assign(np, 0.f);
  gt.position.assign(3 * np, 0.f); gt.normal.assign(3 * np, 0.f); gt.uv.assign(2 * np, 0.f);
  gt.surface_id.assign(np, -1.f); gt.prim_id.assign(np, -1.f);
  if (log) log->tiles.assign(n_tiles, {});

  std::vector<RayCounts> tile_rays(n_tiles);
  std::mutex progress_mutex;
  int tiles_done = 0;
  bool needs_sampling = settings_.max_depth > 1;
  for (const Lamp& l : lamps) needs_sampling = needs_sampling || l.radius > 0;

  const TileRenderer tiles{scene_, settings_, cam, lamps, view_key, overrides_, outs, scene_has_plastic_, needs_sampling};
  auto& scratch_pool = scratch_->pool;
  tbb::parallel_for(0, n_tiles, [&](int tile) {
    set_flush_to_zero();
    Tracer tracer(scene_, log ? &log->tiles[tile] : nullptr);
    const int x0 = (tile % tiles_x) * T, y0 = (tile / tiles_x) * T;
    tiles.render({x0, y0, std::min(W, x0 + T), std::min(H, y0 + T)}, scratch_pool.local(), tracer, tile_rays[tile]);
    if (progress) {
      std::lock_guard<std::mutex> lock(progress_mutex);
      progress(++tiles_done, n_tiles);
    }
  });
  for (const RayCounts& r : tile_rays) out.rays += r;
}

uint64_t replay_rays(const Scene& scene, const RayLog& log, ReplayCalls calls) {
  // Returns the number of rays that hit (or were occluded); the caller knows the total.
  std::vector<uint64_t> counts(log.tiles.size(), 0);
  tbb::parallel_for(size_t(0), log.tiles.size(), [&](size_t t) {
    set_flush_to_zero();
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    const std::vector<RecordedRay>& rays = log.tiles[t];
    std::vector<RTCRayHit> stream;
    uint64_t hits = 0;
    for (size_t a = 0; a < rays.size();) {
      size_t b = a + 1;  // [a, b): one call's rays
      if (calls == ReplayCalls::renderer_streams)
        while (b < rays.size() && !rays[b].stream_start) ++b;
      stream.resize(b - a);
      for (size_t i = a; i < b; ++i) {
        const RecordedRay& r = rays[i];
        RTCRayHit& rh = stream[i - a];
        rh.ray.org_x = r.org[0]; rh.ray.org_y = r.org[1]; rh.ray.org_z = r.org[2];
        rh.ray.dir_x = r.dir[0]; rh.ray.dir_y = r.dir[1]; rh.ray.dir_z = r.dir[2];
        rh.ray.tnear = r.tnear; rh.ray.tfar = r.tfar; rh.ray.time = 0; rh.ray.mask = 0xFFFFFFFFu;
        rh.ray.id = 0; rh.ray.flags = 0;
        rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
      }
      const bool occlusion = rays[a].occlusion;
      if (calls == ReplayCalls::one_per_ray) {
        if (occlusion) rtcOccluded1(scene.embree(), &ctx, &stream[0].ray);
        else rtcIntersect1(scene.embree(), &ctx, &stream[0]);
      } else if (occlusion) {
        rtcOccluded1M(scene.embree(), &ctx, &stream[0].ray, unsigned(b - a), sizeof(RTCRayHit));
      } else {
        rtcIntersect1M(scene.embree(), &ctx, stream.data(), unsigned(b - a), sizeof(RTCRayHit));
      }
      for (const RTCRayHit& rh : stream) hits += occlusion ? rh.ray.tfar < 0 : rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
      a = b;
    }
    counts[t] = hits;
  });
  uint64_t n = 0;
  for (uint64_t c : counts) n += c;
  return n;
}

}  // namespace cider
