// The subsurface-scattering plastic: the rough dielectric interface (Fresnel, generalised
// reciprocity, sampling consistent with evaluation), the Henyey-Greenstein phase function,
// energy conservation of the random walk, a semi-infinite slab's reflectance against
// Chandrasekhar's H-function, and the rendered plastic (point lamps reach the interior;
// deterministic for any thread count; ceramic scenes do not take the plastic path).
#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <cmath>
#include <random>

#include <nlohmann/json.hpp>

#include "cider/dielectric.h"
#include "cider/error.h"
#include "cider/integrator.h"
#include "cider/scene.h"
#include "cider/subsurface.h"
#include "test_util.h"

using namespace cider;

namespace {

Vec3 uniform_sphere(std::mt19937_64& g) {
  std::uniform_real_distribution<double> U(0, 1);
  double z = 1 - 2 * U(g), r = std::sqrt(std::max(0.0, 1 - z * z)), phi = 2 * test::kPi * U(g);
  return {r * std::cos(phi), r * std::sin(phi), z};
}

// Closest hit of a scene as the walk wants it: the surface point and its distance.
auto scene_hit(const Scene& s) {
  return [&s](const Vec3& org, const Vec3& dir) -> std::optional<std::pair<SurfacePoint, double>> {
    auto sp = s.intersect(org, dir);
    if (!sp) return std::nullopt;
    return std::make_pair(*sp, glm::length(sp->p - org));
  };
}

// Light returned by `medium` filling `scene` for a collimated beam entering at `p` (outward
// geometric normal `ng`) along `dir_in` with throughput `entering`, by two estimators: the
// mean throughput of the walks that leave (`exited`), and the mean over walks of the sum
// over boundary vertices of throughput x exit probability (`nee`), which is what next-event
// estimation under unit radiance from every direction would return. {mean, standard error}.
struct Returned {
  double exited, exited_se, nee, nee_se;
  int lost = 0;
};
Returned returned_light(const Scene& scene, const PlasticMedium& m, const Vec3& p, const Vec3& ng, const Vec3& dir_in,
                        double entering, int paths, uint64_t seed) {
  Returned out{};
  double s1 = 0, s2 = 0, n1 = 0, n2 = 0;
  for (int i = 0; i < paths; ++i) {
    Rng rng(hash_ids({seed, uint64_t(i)}));
    double nee = 0;
    auto boundary = [&](const SurfacePoint&, const Frame&, const Vec3& beta, double T) { nee += beta.x * T; };
    WalkResult w = random_walk(m, p - ng * scene.ray_epsilon(), dir_in, Vec3(entering), rng, scene_hit(scene), boundary,
                               scene.ray_epsilon());
    const double ex = w.end == WalkResult::End::Exited ? w.beta.x : 0.0;
    if (w.end == WalkResult::End::Lost) ++out.lost;
    s1 += ex;
    s2 += ex * ex;
    n1 += nee;
    n2 += nee * nee;
  }
  auto se = [&](double a, double b) { return std::sqrt(std::max(0.0, b / paths - (a / paths) * (a / paths)) / paths); };
  out.exited = s1 / paths;
  out.exited_se = se(s1, s2);
  out.nee = n1 / paths;
  out.nee_se = se(n1, n2);
  return out;
}

// Chandrasekhar's H-function for isotropic scattering of albedo a, by iterating
//   1 / H(mu) = sqrt(1 - a) + (a / 2) int_0^1 mu' H(mu') / (mu + mu') dmu'
// (Chandrasekhar 1960, Radiative Transfer, ch. V, eq. 5.? in the "alternative form"; the
// iteration is the classical one) with Gauss-Legendre quadrature on [0, 1].
double chandrasekhar_h(double a, double mu) {
  const int n = 64;
  std::vector<double> x(n), w(n);
  for (int i = 0; i < n; ++i) {  // Legendre roots by Newton's method
    double z = std::cos(test::kPi * (i + 0.75) / (n + 0.5)), pp = 0;
    for (int it = 0; it < 100; ++it) {
      double p1 = 1, p2 = 0;
      for (int j = 0; j < n; ++j) {
        double p3 = p2;
        p2 = p1;
        p1 = ((2 * j + 1) * z * p2 - j * p3) / (j + 1);
      }
      pp = n * (z * p1 - p2) / (z * z - 1);
      double z1 = z;
      z = z1 - p1 / pp;
      if (std::abs(z - z1) < 1e-15) break;
    }
    x[i] = 0.5 * (1 - z);
    w[i] = 1.0 / ((1 - z * z) * pp * pp);  // 2 / ((1 - z^2) P'^2), halved for [0, 1]
  }
  std::vector<double> h(n, 1.0);
  auto eval = [&](double m) {
    double s = 0;
    for (int j = 0; j < n; ++j) s += w[j] * x[j] * h[j] / (m + x[j]);
    return 1.0 / (std::sqrt(1 - a) + a / 2 * s);
  };
  for (int it = 0; it < 20000; ++it) {
    std::vector<double> next(n);
    double change = 0;
    for (int i = 0; i < n; ++i) {
      next[i] = eval(x[i]);
      change = std::max(change, std::abs(next[i] - h[i]));
    }
    h = next;
    if (change < 1e-13) break;
  }
  return eval(mu);
}

Mesh box_mesh(const Vec3& lo, const Vec3& hi) {
  Mesh m;
  m.name = "box";
  for (int i = 0; i < 8; ++i)
    m.positions.push_back(glm::vec3(i & 1 ? hi.x : lo.x, i & 2 ? hi.y : lo.y, i & 4 ? hi.z : lo.z));
  // Outward counter-clockwise faces.
  const uint32_t q[6][4] = {{0, 2, 3, 1}, {4, 5, 7, 6}, {0, 1, 5, 4}, {2, 6, 7, 3}, {0, 4, 6, 2}, {1, 3, 7, 5}};
  for (const auto& f : q) m.indices.insert(m.indices.end(), {f[0], f[1], f[2], f[0], f[2], f[3]});
  return m;
}

MaterialField plastic_material(const PlasticMedium& m) {
  MaterialField f = MaterialField::lambert(Vec3(0.0), "plastic");
  f.plastic = m;
  return f;
}

}  // namespace

TEST(Dielectric, FresnelMatchesClosedForms) {
  // Normal incidence: ((eta - 1) / (eta + 1))^2, from either side.
  EXPECT_NEAR(fresnel_dielectric(1.0, 1.5), 0.04, 1e-12);
  EXPECT_NEAR(fresnel_dielectric(-1.0, 1.5), 0.04, 1e-12);
  // Total internal reflection beyond the critical angle asin(1 / 1.5) from inside.
  const double crit = std::asin(1 / 1.5);
  EXPECT_EQ(fresnel_dielectric(-std::cos(crit + 0.01), 1.5), 1.0);
  EXPECT_LT(fresnel_dielectric(-std::cos(crit - 0.01), 1.5), 1.0);
  // The same ray seen from both sides has the same reflectance (Stokes relations).
  for (double deg : {10.0, 30.0, 60.0, 85.0}) {
    double ci = std::cos(deg * test::kPi / 180), si = std::sin(deg * test::kPi / 180);
    double ct = std::sqrt(1 - si * si / (1.5 * 1.5));
    EXPECT_NEAR(fresnel_dielectric(ci, 1.5), fresnel_dielectric(-ct, 1.5), 1e-12) << deg;
  }
  EXPECT_NEAR(fresnel_dielectric(0.3, 1.0), 0.0, 1e-15);  // index-matched: no reflection
}

TEST(Dielectric, GeneralisedReciprocity) {
  // Radiance mode: f(wo, wi) / eta_o^2 = f(wi, wo) / eta_i^2 (Veach 1997, eq. 5.14).
  const RoughDielectric d(1.5, 0.3);
  std::mt19937_64 g(3);
  int transmissions = 0, reflections = 0;
  for (int i = 0; i < 20000; ++i) {
    Vec3 a = uniform_sphere(g), b = uniform_sphere(g);
    double fab = d.eval(a, b), fba = d.eval(b, a);
    if (fab == 0 && fba == 0) continue;
    double eta_a = a.z > 0 ? 1.0 : 1.5, eta_b = b.z > 0 ? 1.0 : 1.5;
    // Relative 1e-7: the half vector of near-grazing pairs loses a few digits.
    EXPECT_NEAR(fab / (eta_a * eta_a), fba / (eta_b * eta_b), 1e-7 * std::max(fab, fba)) << i;
    (a.z * b.z > 0 ? reflections : transmissions)++;
  }
  EXPECT_GT(transmissions, 500);
  EXPECT_GT(reflections, 500);
}

TEST(Dielectric, SamplingAgreesWithEvaluation) {
  // For fixed wo: E[f |cos| / pdf] over sample() equals the integral of f |cos| over the
  // sphere (estimated with uniform directions), and the pdf integrates to the fraction of
  // draws that succeed. Both sides are Monte Carlo: 5 standard errors.
  for (double alpha : {0.1, 0.4}) {
    const RoughDielectric d(1.5, alpha);
    for (double theta_deg : {20.0, 60.0, 150.0, 170.0}) {  // > 90: from inside
      const double th = theta_deg * test::kPi / 180;
      const Vec3 wo(std::sin(th), 0, std::cos(th));
      std::mt19937_64 g(11);
      std::uniform_real_distribution<double> U(0, 1);
      const int n = 200000;
      double sw = 0, sw2 = 0, ok = 0;
      for (int i = 0; i < n; ++i) {
        auto s = d.sample(wo, U(g), U(g), U(g));
        if (!s) continue;
        ok += 1;
        // The sample's f and pdf are what eval and pdf say at its direction.
        if (i % 97 == 0) {
          EXPECT_NEAR(s->f, d.eval(wo, s->wi), 1e-9 * s->f);
          EXPECT_NEAR(s->pdf, d.pdf(wo, s->wi), 1e-9 * s->pdf);
        }
        const double w = s->weight();
        sw += w;
        sw2 += w * w;
      }
      double si = 0, si2 = 0, sp = 0, sp2 = 0;
      for (int i = 0; i < n; ++i) {
        const Vec3 wi = uniform_sphere(g);
        const double v = d.eval(wo, wi) * std::abs(wi.z) * 4 * test::kPi, p = d.pdf(wo, wi) * 4 * test::kPi;
        si += v;
        si2 += v * v;
        sp += p;
        sp2 += p * p;
      }
      auto se = [&](double s, double s2) { return std::sqrt(std::max(0.0, s2 / n - (s / n) * (s / n)) / n); };
      EXPECT_NEAR(sw / n, si / n, 5 * (se(sw, sw2) + se(si, si2))) << "alpha " << alpha << " theta " << theta_deg;
      EXPECT_NEAR(ok / n, sp / n, 5 * (std::sqrt(ok / n * (1 - ok / n) / n) + se(sp, sp2)))
          << "alpha " << alpha << " theta " << theta_deg;
    }
  }
}

TEST(Subsurface, HenyeyGreensteinIsNormalisedAndHasMeanCosineG) {
  for (double g : {0.0, 0.5, -0.3, 0.9}) {
    // Normalisation over the sphere: 2 pi int_{-1}^{1} p(c) dc = 1 (midpoint rule).
    double integral = 0;
    const int n = 200000;
    for (int i = 0; i < n; ++i) integral += 2 * test::kPi * hg_phase(-1 + (i + 0.5) * 2.0 / n, g) * 2.0 / n;
    EXPECT_NEAR(integral, 1.0, 1e-4) << g;
    // Samples have mean cosine g with the forward direction.
    const Vec3 fwd = glm::normalize(Vec3(0.3, -0.5, 0.8));
    Rng rng(5);
    double mean = 0;
    for (int i = 0; i < n; ++i) {
      double u1 = rng.uniform(), u2 = rng.uniform();
      mean += glm::dot(sample_hg(fwd, g, u1, u2), fwd) / n;
    }
    EXPECT_NEAR(mean, g, 5e-3) << g;
  }
}

TEST(Subsurface, NonAbsorbingInteriorWithALosslessInterfaceReturnsAllEnergy) {
  // A sphere of albedo 1 behind a smooth interface (F + T = 1 at every crossing): light
  // arriving at theta_o is reflected (F) or enters (1 - F) and, after any number of internal
  // reflections, leaves: F + (1 - F) = 1. The next-event weights (throughput x exit
  // probability, summed over the walk) must add up to the same.
  auto scene = test::single_mesh_scene(test::sphere_mesh({0, 0, 0}, 0.02, 48, 96), MaterialField::lambert(Vec3(0.0), "x"));
  PlasticMedium m;
  m.albedo = Vec3(1.0);
  m.mean_free_path = 2e-3;
  const Vec3 ng(0, 0, 1), p(0, 0, 0.02);
  Rng dirs(9);
  for (double deg : {0.0, 45.0, 80.0}) {
    const double F = fresnel_dielectric(std::cos(deg * test::kPi / 180), m.ior);
    const Vec3 dir = cosine_direction(-ng, dirs.uniform(), dirs.uniform());
    Returned r = returned_light(*scene, m, p, ng, dir, 1 - F, 4000, 1);
    EXPECT_NEAR(F + r.exited, 1.0, 1e-12) << deg;  // every walk leaves, with throughput 1 - F
    EXPECT_NEAR(F + r.nee, 1.0, 5 * r.nee_se + 1e-12) << deg;
    EXPECT_EQ(r.lost, 0);
  }
  // An absorbing interior returns less, by both estimators alike.
  m.albedo = Vec3(0.9);
  Returned a = returned_light(*scene, m, p, ng, -ng, 1.0, 4000, 3);
  EXPECT_LT(a.exited, 0.9);
  EXPECT_NEAR(a.exited, a.nee, 5 * (a.exited_se + a.nee_se));
}

TEST(Subsurface, SemiInfiniteSlabMatchesChandrasekhar) {
  // Reference: the plane albedo of a semi-infinite, index-matched, isotropically scattering
  // medium lit at normal incidence, A(1) = 1 - H(1) sqrt(1 - a) (Chandrasekhar 1960,
  // Radiative Transfer, ch. IV-V; values also in van de Hulst 1980, Multiple Light
  // Scattering, vol. 1). First the H solver against an exact identity, the zeroth moment
  // int_0^1 H(mu) dmu = 2 (1 - sqrt(1 - a)) / a (Chandrasekhar 1960, ch. V).
  for (double a : {0.5, 0.9, 0.99}) {
    double m0 = 0;
    const int n = 2000;
    for (int i = 0; i < n; ++i) m0 += chandrasekhar_h(a, (i + 0.5) / n) / n;
    EXPECT_NEAR(m0, 2 * (1 - std::sqrt(1 - a)) / a, 1e-5) << a;
  }
  // The slab: a 2 m box, mean free path 1 cm (100 free paths to the sides, 200 deep).
  auto scene = test::single_mesh_scene(box_mesh({-1, -2, -1}, {1, 0, 1}), MaterialField::lambert(Vec3(0.0), "x"));
  PlasticMedium m;
  m.ior = 1.0;
  m.mean_free_path = 0.01;
  m.anisotropy = 0;
  for (double a : {0.5, 0.9, 0.99}) {
    m.albedo = Vec3(a);
    const double expect = 1 - chandrasekhar_h(a, 1.0) * std::sqrt(1 - a);
    Returned r = returned_light(*scene, m, {0, 0, 0}, {0, 1, 0}, {0, -1, 0}, 1.0, 50000, 11);
    const double mean = r.exited, se = r.exited_se;
    const int lost = r.lost;
    std::fprintf(stderr, "slab albedo %.2f: walk %.4f +- %.4f, Chandrasekhar %.4f\n", a, mean, se, expect);
    EXPECT_NEAR(mean, expect, 4 * se + 5e-4) << a;
    EXPECT_NEAR(r.nee, expect, 4 * r.nee_se + 5e-4) << a;
    EXPECT_EQ(lost, 0);
  }
}

namespace {
// A plastic sphere under one point lamp behind it, seen by a camera in front.
struct BacklitSphere {
  std::unique_ptr<Scene> scene;
  PinholeCamera cam;
  std::vector<Lamp> lamps;
};
BacklitSphere backlit_sphere(bool plastic) {
  PlasticMedium m;
  m.albedo = Vec3(0.99, 0.9, 0.6);
  m.mean_free_path = 2e-3;
  m.roughness = 0.15;
  BacklitSphere b;
  MaterialField mat = plastic ? plastic_material(m) : MaterialField::lambert(Vec3(0.7), "matte");
  b.scene = test::single_mesh_scene(test::sphere_mesh({0, 0, 0}, 0.01, 64, 128), mat);
  b.cam = PinholeCamera::look_at(Intrinsics{48, 48, 400, 400, 23.5, 23.5}, {0, 0, 0.1}, {0, 0, 0});
  b.lamps = {Lamp{{0.05, 0, -0.1}, 1.0, 0.0}};  // behind and to the side: half the visible disc is unlit
  return b;
}
}  // namespace

TEST(Subsurface, PointLampsLightTheInteriorThroughTheInterface) {
  // Light enters on the lit side and leaves where the lamp cannot reach: the plastic glows
  // on the camera's side of the terminator; a matte sphere is black there.
  RenderSettings rs;
  rs.spp = 16;
  for (bool plastic : {true, false}) {
    BacklitSphere b = backlit_sphere(plastic);
    Integrator integ(*b.scene, rs);
    ViewResult v = integ.render_view(b.cam, b.lamps, 0);
    // Pixels on the sphere facing away from the lamp (n . to_lamp < -0.2).
    double sum = 0;
    int count = 0;
    for (int i = 0; i < 48 * 48; ++i) {
      if (v.truth.mask[i] < 1) continue;
      Vec3 n(v.truth.normal[3 * i], v.truth.normal[3 * i + 1], v.truth.normal[3 * i + 2]);
      Vec3 p(v.truth.position[3 * i], v.truth.position[3 * i + 1], v.truth.position[3 * i + 2]);
      if (glm::dot(n, glm::normalize(b.lamps[0].position - p)) > -0.2) continue;
      sum += v.images[0].rgb[3 * i];
      ++count;
    }
    ASSERT_GT(count, 50);
    if (plastic) {
      EXPECT_GT(sum / count, 1e-3) << "translucency";
      EXPECT_GT(v.rays.subsurface, 0u);
      // Embree's traversal is not perfectly watertight even in robust mode; walks that slip
      // out are counted, and must be rare.
      EXPECT_GT(v.rays.walks, 10000u);
      EXPECT_LE(v.rays.walks_lost, v.rays.walks / 10000);
      EXPECT_EQ(v.rays.walks_truncated, 0u);
    } else {
      EXPECT_EQ(sum, 0.0);
      EXPECT_EQ(v.rays.subsurface, 0u);  // a scene without plastic never takes the walk
    }
  }
}

TEST(Subsurface, RenderIsIdenticalForAnyThreadCount) {
  BacklitSphere b = backlit_sphere(true);
  RenderSettings rs;
  rs.spp = 4;
  rs.tile_size = 8;
  std::vector<float> one, two;
  {
    tbb::global_control c(tbb::global_control::max_allowed_parallelism, 1);
    one = Integrator(*b.scene, rs).render_view(b.cam, b.lamps, 3).images[0].rgb;
  }
  {
    tbb::global_control c(tbb::global_control::max_allowed_parallelism, 2);
    two = Integrator(*b.scene, rs).render_view(b.cam, b.lamps, 3).images[0].rgb;
  }
  EXPECT_EQ(one, two);
}

TEST(Subsurface, MalformedPlasticExtensionNamesTheField) {
  const nlohmann::json good = {{"albedo", {0.9, 0.5, 0.3}}, {"mean_free_path_m", 1e-3}, {"anisotropy", 0.2},
                               {"ior", 1.4}, {"roughness", 0.1}};
  PlasticMedium m = PlasticMedium::from_json(good, "scene.gltf: material \"p\"");
  EXPECT_DOUBLE_EQ(m.ior, 1.4);
  EXPECT_EQ(PlasticMedium::from_json(m.to_json(), "round trip").to_json(), m.to_json());
  auto expect_error = [](nlohmann::json j, const std::string& field) {
    try {
      PlasticMedium::from_json(j, "scene.gltf: material \"p\"");
      ADD_FAILURE() << "accepted " << j.dump();
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("scene.gltf"), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  nlohmann::json j = good;
  j["colour"] = 1;
  expect_error(j, "colour");
  j = good;
  j["mean_free_path_m"] = 0;
  expect_error(j, "mean_free_path_m");
  j = good;
  j["anisotropy"] = 1.0;
  expect_error(j, "anisotropy");
  j = good;
  j["albedo"] = {0.5, 1.2, 0.1};
  expect_error(j, "albedo");
  j = good;
  j["ior"] = "glass";
  expect_error(j, "ior");
}

// The refracting boundary (PlasticMedium::Boundary::refract).

TEST(Dielectric, TransmissionSamplingMatchesItsPdfChiSquare) {
  // sample_transmission's directions against transmission_pdf (chi-square over bins around
  // the refracted direction, mirrored into the upper hemisphere the helper bins), from
  // outside and from inside; each sample's f and pdf are eval's and transmission_pdf's.
  for (double alpha : {0.05, 0.3}) {
    const RoughDielectric d(1.5, alpha);
    for (double theta_deg : {25.0, 70.0, 160.0}) {
      const double th = theta_deg * test::kPi / 180;
      const Vec3 wo(std::sin(th), 0, std::cos(th));
      auto flip = [&](const Vec3& w) { return wo.z > 0 ? Vec3(w.x, w.y, -w.z) : w; };
      const double eta = wo.z > 0 ? 1.5 : 1 / 1.5, sin_t = std::sin(th) / eta;
      const Vec3 refracted(-sin_t, 0, std::sqrt(1 - sin_t * sin_t));  // mirrored: z > 0
      const auto r = test::sampling_chi_square(
          Frame::from_normal(refracted), [&](const Vec3& w) { return d.transmission_pdf(wo, flip(w)); },
          [&](double, double u1, double u2) {
            auto s = d.sample_transmission(wo, u1, u2);
            if (s) {
              EXPECT_NEAR(s->f, d.eval(wo, s->wi), 1e-9 * s->f);
              EXPECT_NEAR(s->pdf, d.transmission_pdf(wo, s->wi), 1e-9 * s->pdf);
            }
            return s ? std::optional<Vec3>(flip(s->wi)) : std::nullopt;
          },
          200'000);
      EXPECT_LT(r.unexpected, 20) << "samples where the density says there are none";
      EXPECT_LT(r.chi2, r.critical) << "alpha " << alpha << " theta " << theta_deg << " dof " << r.dof;
    }
  }
}

TEST(Subsurface, GuidedConnectionSamplesItsDensity) {
  // The guided connection's directions (from a vertex 1 mm below the plane z = 0 towards it,
  // for a lamp up and to the side) against pdf(), which the boundary estimator's MIS weight
  // uses: chi-square, and each sample's pdf is pdf() at its direction. q scales the density.
  for (double alpha : {0.08, 0.3}) {
    const RoughDielectric d(1.5, alpha);
    const GuidedConnection g{Vec3(0.0), Vec3(0, 0, 1), 1.0};
    const Vec3 v(0, 0, -1e-3), lamp(0.3, 0.1, 0.5);
    Vec3 mean(0.0);
    for (int i = 0; i < 64; ++i)
      if (auto s = g.sample(d, v, lamp, (i + 0.5) / 64, 0.37)) mean += s->w;
    const auto r = test::sampling_chi_square(
        Frame::from_normal(glm::normalize(mean)), [&](const Vec3& w) { return g.pdf(d, v, lamp, w); },
        [&](double, double u1, double u2) {
          auto s = g.sample(d, v, lamp, u1, u2);
          if (s) {
            EXPECT_NEAR(s->pdf, g.pdf(d, v, lamp, s->w), 1e-7 * s->pdf);
          }
          return s ? std::optional<Vec3>(s->w) : std::nullopt;
        },
        200'000);
    EXPECT_LT(r.unexpected, 20) << "samples where the density says there are none";
    EXPECT_LT(r.chi2, r.critical) << "alpha " << alpha << " dof " << r.dof;
    const GuidedConnection half{Vec3(0.0), Vec3(0, 0, 1), 0.5};
    const Vec3 w = glm::normalize(mean);
    EXPECT_NEAR(half.pdf(d, v, lamp, w), 0.5 * g.pdf(d, v, lamp, w), 1e-12 * g.pdf(d, v, lamp, w));
  }
}

namespace {
// A slab of plastic, `thickness` thick below z = 0 and 0.4 m wide.
std::unique_ptr<Scene> slab_scene(const PlasticMedium& m, double thickness) {
  return test::single_mesh_scene(box_mesh({-0.2, -0.2, -thickness}, {0.2, 0.2, 0}), plastic_material(m));
}

// Light returned by the slab's subsurface part for a far point lamp at polar angle theta_l
// and a far camera at theta_v (both at azimuth 0, so the gloss lobe, far from the mirror
// direction, adds nothing measurable), as f = L / (E cos theta_l), averaged over a
// 1 cm x 1 cm patch at the centre.
double rendered_slab_brdf(const PlasticMedium& m, double theta_l_deg, double theta_v_deg, int spp, uint64_t seed) {
  auto scene = slab_scene(m, 0.05);
  const double tl = theta_l_deg * test::kPi / 180, tv = theta_v_deg * test::kPi / 180;
  const Vec3 to_lamp(std::sin(tl), 0, std::cos(tl)), to_cam(std::sin(tv), 0, std::cos(tv));
  const Lamp lamp{10.0 * to_lamp, 100.0, 0.0};  // E = 1 W/m^2 at the patch
  const PinholeCamera cam =
      PinholeCamera::look_at(Intrinsics{32, 32, 3200, 3200, 15.5, 15.5}, 1.0 * to_cam, {0, 0, 0}, {0, 1, 0});
  RenderSettings rs;
  rs.spp = spp;
  rs.max_depth = 1;
  rs.seed = seed;
  const ViewResult v = Integrator(*scene, rs).render_view(cam, std::span<const Lamp>(&lamp, 1), 0);
  double sum = 0;
  for (int i = 0; i < 32 * 32; ++i) sum += v.images[0].rgb[3 * i];
  return sum / (32 * 32) / std::cos(tl);
}

// The same by an independent 1-D Monte Carlo: a semi-infinite slab (depth in mean free
// paths), isotropic scattering of albedo a, a smooth boundary of index eta (Snell, Fresnel,
// total internal reflection back into the medium). Light enters refracted with 1 - F; each
// collision's light reaches the surface straight along the camera's refracted direction
// mu (e^(-z / mu) / mu: radiance from a layer), and leaves with 1 - F and the 1 / eta^2 of
// radiance crossing into the lower index.
double slab_brdf_1d(double albedo, double eta, double theta_l_deg, double theta_v_deg, int photons, uint64_t seed) {
  auto fresnel = [&](double cos_o) {  // from outside at cos_o
    const double sin_t = std::sqrt(1 - cos_o * cos_o) / eta, cos_t = std::sqrt(1 - sin_t * sin_t);
    const double rs = (cos_o - eta * cos_t) / (cos_o + eta * cos_t), rp = (eta * cos_o - cos_t) / (eta * cos_o + cos_t);
    return 0.5 * (rs * rs + rp * rp);
  };
  auto inside_cos = [&](double cos_o) { return std::sqrt(1 - (1 - cos_o * cos_o) / (eta * eta)); };
  const double cl = std::cos(theta_l_deg * test::kPi / 180), cv = std::cos(theta_v_deg * test::kPi / 180);
  const double mu_v = inside_cos(cv), exit = (1 - fresnel(cv)) / (eta * eta);
  std::mt19937_64 g(seed);
  std::uniform_real_distribution<double> U(0, 1);
  double sum = 0;
  for (int k = 0; k < photons; ++k) {
    double z = 0, mu = inside_cos(cl), w = 1 - fresnel(cl);  // mu > 0: downwards
    for (;;) {
      z += -std::log(1 - U(g)) * mu;
      if (z < 0) {  // at the surface, going up at -mu
        const double c = -mu, sin_o2 = (1 - c * c) * eta * eta;
        const double R = sin_o2 >= 1 ? 1.0 : fresnel(std::sqrt(1 - sin_o2));
        if (U(g) >= R) break;  // leaves (counted by the collisions' estimates)
        z = 0;  // reflected: a fresh flight from the surface (the exponential has no memory)
        mu = -mu;
        continue;
      }
      w *= albedo;
      sum += w / (4 * test::kPi) * std::exp(-z / mu_v) / mu_v;
      if (w < 1e-3) {
        if (U(g) >= 0.1) break;
        w /= 0.1;
      }
      mu = 1 - 2 * U(g);
      if (mu == 0) mu = 1e-12;
    }
  }
  return sum / photons * exit;
}
}  // namespace

TEST(Subsurface, RefractingWalkLeavesWithAllTheEnergyAtAlbedoOne) {
  // White furnace: a slab 2 mean free paths thick of albedo 1 behind a nearly smooth
  // interface (alpha 0.01: the single-scattering microfacet model loses under 1e-3 there).
  // Whatever enters leaves through one face or the other, after any number of internal
  // reflections: the walks' exit throughput is the entering one. Rougher, the microfacet
  // model's own loss shows (each internal reflection keeps G / G1 < 1, and some sampled
  // microfacets reflect into the surface), compounded by total internal reflection: measured
  // 0.94 at alpha 0.08 (the bundled plastic's) and 0.70 at 0.3 (docs/decisions.md); the walk
  // must not make energy.
  for (double alpha : {0.01, 0.08, 0.3}) {
    PlasticMedium m;
    m.albedo = Vec3(1.0);
    m.mean_free_path = 1e-3;
    m.roughness = alpha;
    auto scene = slab_scene(m, 2e-3);
    const RoughDielectric d = m.interface();
    Rng rng(5);
    const int n = 20000;
    double entered = 0, left = 0, left2 = 0;
    int lost = 0, top = 0;
    for (int i = 0; i < n; ++i) {
      const Vec3 wo = cosine_direction(Vec3(0, 0, 1), rng.uniform(), rng.uniform());
      const double u1 = rng.uniform(), u2 = rng.uniform();
      const auto s = d.sample_transmission(wo, u1, u2);
      if (!s) continue;
      const double w0 = s->weight();
      auto hit = scene_hit(*scene);
      WalkResult r = refracting_walk(
          m, Vec3(0, 0, -scene->ray_epsilon()), s->wi, Vec3(w0), Vec3(0.0), Vec3(0, 0, 1), rng, hit,
          [](const ScatterVertex&, const Vec3&) {},
          [](const SurfacePoint&, const Frame&, const Vec3&, const Vec3&, const ScatterVertex*, double) {},
          scene->ray_epsilon());
      // Radiance mode: entering carries 1 / eta^2 (in w0), leaving eta^2 back.
      const double out = r.end == WalkResult::End::Exited ? r.beta.x : 0.0;
      lost += r.end == WalkResult::End::Lost;
      top += r.end == WalkResult::End::Exited && r.point.z > -1e-6;
      entered += w0 * 1.5 * 1.5;
      left += out;
      left2 += out * out;
    }
    const double kept = left / entered, se = std::sqrt(left2 / n - std::pow(left / n, 2)) / std::sqrt(double(n)) / (entered / n);
    std::printf("alpha %.2f: exits / entries %.5f +- %.5f (%d of %d walks through the top)\n", alpha, kept, se, top, n);
    EXPECT_EQ(lost, 0);
    EXPECT_GT(top, n / 10);
    EXPECT_LT(top, n * 9 / 10);
    if (alpha < 0.05) {
      EXPECT_NEAR(kept, 1.0, 1e-3 + 5 * se);
    } else {
      EXPECT_LT(kept, 1.0 + 5 * se);
      EXPECT_GT(kept, alpha < 0.1 ? 0.9 : 0.6);
    }
  }
}

TEST(Subsurface, RefractingSlabMatchesAOneDimensionalMonteCarlo) {
  // The rendered subsurface response of a thick slab (albedo 0.9, IOR 1.5, alpha 0.01 for a
  // nearly smooth boundary) against slab_brdf_1d's smooth one: the camera's refracted entry,
  // the walk, both lamp estimators and their weights. The diffuse boundary model is printed
  // beside it (it is not this physics).
  PlasticMedium m;
  m.albedo = Vec3(0.9);
  m.mean_free_path = 2e-3;
  m.roughness = 0.01;
  for (auto [tl, tv] : {std::pair{30.0, 50.0}, std::pair{60.0, 10.0}}) {
    const double rendered = rendered_slab_brdf(m, tl, tv, 256, 1);
    const double reference = slab_brdf_1d(0.9, 1.5, tl, tv, 2'000'000, 7);
    PlasticMedium diffuse = m;
    diffuse.boundary = PlasticMedium::Boundary::diffuse;
    const double old = rendered_slab_brdf(diffuse, tl, tv, 64, 1);
    std::printf("lamp %.0f deg, camera %.0f deg: rendered %.5f, 1-D Monte Carlo %.5f (ratio %.4f); diffuse "
                "boundary %.5f (ratio %.4f)\n",
                tl, tv, rendered, reference, rendered / reference, old, old / reference);
    EXPECT_NEAR(rendered / reference, 1.0, 0.015) << tl << " " << tv;
  }
}

TEST(Subsurface, RefractingSlabIsReciprocal) {
  // f(l, v) = f(v, l): lamp and camera swapped (alpha 0.3, the slab).
  PlasticMedium m;
  m.albedo = Vec3(0.9);
  m.mean_free_path = 2e-3;
  m.roughness = 0.3;
  const double a = rendered_slab_brdf(m, 20, 65, 256, 1), b = rendered_slab_brdf(m, 65, 20, 256, 2);
  std::printf("f(20, 65) %.5f, f(65, 20) %.5f\n", a, b);
  EXPECT_NEAR(a / b, 1.0, 0.015);
}
