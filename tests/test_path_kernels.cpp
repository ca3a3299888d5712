// The general path's vectorised next-event kernel (renderer/src/shading_kernels.h) against
// the scalar definitions it vectorises: uniform cone sampling of a sphere lamp, the Lafortune
// BRDF (Lafortune::eval) and its sampling density (Lafortune::pdf) in the power heuristic.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "cider/lafortune.h"
#include "cider/rng.h"
#include "shading_kernels.h"

namespace cider {
namespace {

constexpr double kPi = std::numbers::pi;

struct TestVertex {
  Vec3 p, ng;
  Frame frame;
  Vec3 wo;
  Lafortune brdf;
  Lafortune::LobeAxes axes;
  Lafortune::Strategy strategy;
  uint64_t stream;
};

// The vertices' batch, as the integrator lays it out (kernels::VertexColumns).
kernels::VertexColumns columns(const std::vector<TestVertex>& vs, int lobes) {
  kernels::VertexColumns c;
  c.resize(vs.size(), lobes);
  for (size_t i = 0; i < vs.size(); ++i) {
    const TestVertex& v = vs[i];
    c.set(i, v.p, v.ng, v.frame, v.brdf, v.axes, v.strategy, v.stream);
  }
  return c;
}

Vec3 unit(std::mt19937_64& g, double z_min = -1.0) {
  std::uniform_real_distribution<double> u(-1, 1);
  for (;;) {
    Vec3 v{u(g), u(g), u(g)};
    const double l = glm::length(v);
    if (l > 0.1 && l <= 1 && v.z / l >= z_min) return v / l;
  }
}

// Random Lafortune vertices: a broad and a sharp lobe (sharp ones up to n = 5000), some with
// one lobe; `huge`: lobes whose peak |s|^n exceeds e^80 (the kernel's exact branch).
std::vector<TestVertex> vertices(std::mt19937_64& g, size_t n, bool huge) {
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<TestVertex> out;
  for (size_t i = 0; i < n; ++i) {
    TestVertex v;
    v.p = Vec3(u(g) - 0.5, u(g) - 0.5, u(g) - 0.5) * 0.1;
    v.frame = Frame::from_normal(unit(g));
    // The geometric normal within 0.3 rad of the shading normal.
    v.ng = glm::normalize(v.frame.n + 0.3 * (u(g) - 0.5) * v.frame.t);
    v.wo = unit(g, 0.05);
    v.brdf.rho_d = Vec3(u(g), u(g), u(g)) * 0.6;
    v.brdf.lobe_count = i % 5 == 0 ? 1 : 2;
    const double c0 = 0.5 + 0.5 * u(g), c1 = huge ? 1.6 + u(g) : 0.9 + 0.1 * u(g);
    v.brdf.lobes[0] = {-c0, -c0, c0, 2.0 + 20.0 * u(g)};
    v.brdf.lobes[1] = {-c1, -c1, c1, huge ? 300.0 + 100 * u(g) : std::exp(std::log(50.0) + u(g) * std::log(100.0))};
    v.axes = v.brdf.axes(v.wo);
    v.strategy = v.brdf.strategy(v.wo);
    v.stream = splitmix64(1000 + i);
    out.push_back(v);
  }
  return out;
}

// The double-precision cone sample of the path shader's lamp_sample: direction, distance to
// the lamp's surface, and sin of the angle from the cone's axis.
struct ConeSample {
  Vec3 dir;
  double dist = 0, sin_t = 0, pdf = 0;
};
ConeSample cone_sample(const TestVertex& v, const kernels::SphereLamp& lamp, const Vec3& centre, double radius) {
  ConeSample c;
  const uint64_t key = splitmix64(v.stream ^ lamp.stream_hash) + lamp.draw;
  const double u1 = unit_double(splitmix64(key)), u2 = unit_double(splitmix64(key + 1));
  const Vec3 d = centre - v.p;
  const double dist = glm::length(d), sin2 = radius * radius / (dist * dist);
  const double cos_max = std::sqrt(1 - sin2), one_minus_cos = 1 - cos_max;
  const double cos_t = 1 - u1 * one_minus_cos, phi = 2 * kPi * u2;
  c.sin_t = std::sqrt(1 - cos_t * cos_t);
  c.dir = Frame::from_normal(d / dist).to_world({c.sin_t * std::cos(phi), c.sin_t * std::sin(phi), cos_t});
  c.dist = dist * cos_t - std::sqrt(radius * radius - dist * dist * c.sin_t * c.sin_t);
  c.pdf = 1 / (2 * kPi * one_minus_cos);
  return c;
}

// The scalar estimate in direction `dir` (the path shader's direct() with MIS): f_r cos L_e
// / pdf_cone times the power heuristic against Lafortune::pdf; lit: above both horizons.
struct Estimate {
  bool lit = false;
  Vec3 value;
  double margin = 0;  // how far the direction is from either horizon (cosine)
};
Estimate estimate(const TestVertex& v, const Vec3& dir, double pdf_cone, double radius) {
  Estimate e;
  const Vec3 wi = v.frame.to_local(dir);
  e.margin = std::min(std::abs(glm::dot(dir, v.ng)), std::abs(wi.z));
  e.lit = glm::dot(dir, v.ng) > 0 && wi.z > 0;
  if (!e.lit) return e;
  const double pdf_brdf = v.brdf.pdf(v.strategy, wi);
  const double mis = pdf_cone * pdf_cone / (pdf_cone * pdf_cone + pdf_brdf * pdf_brdf);
  const double radiance = 4.0 / (kPi * radius * radius);
  e.value = v.brdf.eval(wi, v.wo, v.axes) * (wi.z * radiance / pdf_cone * mis);
  return e;
}

// The kernel's cone sample within its documented distance of the double-precision one
// (5e-7 sin_t: its azimuth, sin and cos are single precision), its distance within 1e-9;
// its estimate in that direction within 1e-5 of the scalar definition (the lobe powers are
// single precision, documented below 1e-6 where a lobe exceeds e^-5 of its peak); the same
// vertices lit (away from a horizon), skipped vertices never. Lamps near and far (MIS
// weights from about 0.5 to 1), with and without the exact branch for huge peaks.
TEST(PathKernels, SphereLampEstimatesMatchTheScalarDefinition) {
  std::mt19937_64 g(11);
  for (bool huge : {false, true}) {
    const std::vector<TestVertex> vs = vertices(g, 512, huge);
    kernels::VertexColumns c = columns(vs, 2);
    uint8_t* skip = c.skip();
    for (size_t i = 0; i < vs.size(); i += 7) skip[i] = 1;
    const kernels::VertexBatch batch = c.batch();
    ASSERT_EQ(batch.peak_representable, !huge);
    kernels::SphereLampBuffers buffers;
    buffers.resize(vs.size());
    const kernels::SphereLampOut out = buffers.out();
    size_t lit_total = 0, worst_at = 0, mis_below_09 = 0;
    double worst = 0, worst_dir = 0;
    for (int l = 0; l < 12; ++l) {
      // Vertices lie within 0.09 of the origin, outside every lamp.
      const Vec3 centre = unit(g) * (l % 2 == 0 ? 0.4 : 0.6);
      const double radius = l % 2 == 0 ? 0.25 : 0.005;
      const kernels::SphereLamp lamp{centre.x, centre.y, centre.z, radius * radius, 4.0 / (kPi * radius * radius),
                                     splitmix64(uint64_t(l + 1)), uint64_t(2 * (l % 3))};
      const size_t n_lit = kernels::direct_sphere_lamp(batch, lamp, out);
      std::vector<int> slot(vs.size(), -1);
      for (size_t t = 0; t < n_lit; ++t) slot[out.lit[t]] = int(t);
      for (size_t i = 0; i < vs.size(); ++i) {
        const ConeSample ref = cone_sample(vs[i], lamp, centre, radius);
        const Vec3 dir{out.dx[i], out.dy[i], out.dz[i]};
        worst_dir = std::max(worst_dir, glm::length(dir - ref.dir) / (5e-7 * ref.sin_t + 1e-12));
        EXPECT_NEAR(out.dist[i], ref.dist, 1e-9);
        if (skip[i]) {
          EXPECT_EQ(slot[i], -1) << "a skipped vertex was estimated";
          continue;
        }
        const Estimate e = estimate(vs[i], dir, ref.pdf, radius);
        if (e.margin < 1e-9) continue;  // on a horizon: either answer is right
        ASSERT_EQ(slot[i] >= 0, e.lit) << "vertex " << i << " lamp " << l;
        if (!e.lit) continue;
        ++lit_total;
        const double pdf_brdf = vs[i].brdf.pdf(vs[i].strategy, vs[i].frame.to_local(dir));
        mis_below_09 += ref.pdf * ref.pdf / (ref.pdf * ref.pdf + pdf_brdf * pdf_brdf) < 0.9;
        const Vec3 got{out.r[slot[i]], out.g[slot[i]], out.b[slot[i]]};
        for (int ch = 0; ch < 3; ++ch) {
          const double rel = std::abs(got[ch] - e.value[ch]) / std::max(e.value[ch], 1e-300);
          if (rel > worst) worst = rel, worst_at = i;
        }
      }
    }
    EXPECT_GT(lit_total, 1000u);
    EXPECT_GT(mis_below_09, 10u) << "the MIS weight is tested where it matters";
    EXPECT_LE(worst_dir, 1.0);
    EXPECT_LT(worst, 1e-5) << "vertex " << worst_at << (huge ? " (huge peaks)" : "");
  }
}

// The lamp-hit distances against the closed form of a ray-sphere intersection.
TEST(PathKernels, SphereLampHitsMatchTheClosedForm) {
  std::mt19937_64 g(5);
  std::uniform_real_distribution<double> u(-1, 1);
  const Vec3 centre{0.1, 0.5, -0.2};
  const double radius = 0.05;
  const kernels::SphereLamp lamp{centre.x, centre.y, centre.z, radius * radius, 0, 0, 0};
  const size_t n = 4096;
  std::vector<double> c(7 * n);
  int hits = 0;
  std::vector<Vec3> o(n), d(n);
  for (size_t i = 0; i < n; ++i) {
    o[i] = Vec3(u(g), u(g), u(g)) * 0.1;
    // Aim near the lamp so that about half of the rays hit it.
    d[i] = glm::normalize(centre + Vec3(u(g), u(g), u(g)) * 0.08 - o[i]);
    if (i % 9 == 0) d[i] = -d[i];  // away from it: never a hit
    for (int q = 0; q < 3; ++q) {
      c[q * n + i] = o[i][q];
      c[(3 + q) * n + i] = d[i][q];
    }
  }
  kernels::sphere_lamp_hits(lamp, n, &c[0], &c[n], &c[2 * n], &c[3 * n], &c[4 * n], &c[5 * n], &c[6 * n]);
  for (size_t i = 0; i < n; ++i) {
    // |o + t d - c|^2 = r^2: t^2 + 2 b t + cc = 0 with b = d.(o - c), cc = |o - c|^2 - r^2.
    const Vec3 oc = o[i] - centre;
    const double b = glm::dot(d[i], oc), cc = glm::dot(oc, oc) - radius * radius, disc = b * b - cc;
    const double t = disc >= 0 && -b > 0 ? -b - std::sqrt(disc) : kernels::kNoHit;
    if (t < kernels::kNoHit) {
      ++hits;
      EXPECT_NEAR(c[6 * n + i], t, 1e-12) << i;
    } else {
      EXPECT_EQ(c[6 * n + i], kernels::kNoHit) << i;
    }
  }
  EXPECT_GT(hits, 1000);
  EXPECT_LT(hits, 3500);
}

}  // namespace
}  // namespace cider
