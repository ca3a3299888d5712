// The renderer against closed-form radiometry, the camera convention against known
// projections, and determinism across thread counts.
#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include <nlohmann/json.hpp>

#include "cider/integrator.h"
#include "cider/rig.h"
#include "test_util.h"

using namespace cider;
using cider::test::kPi;

namespace {

Intrinsics small_intrinsics(int w, int h, double f) {
  return {w, h, f, f, (w - 1) / 2.0, (h - 1) / 2.0};
}

// Renders one image of a scene under one lamp.
ViewResult render(const Scene& s, const PinholeCamera& cam, const Lamp& lamp, RenderSettings rs) {
  Integrator integ(s, rs);
  return integ.render_view(cam, std::span<const Lamp>(&lamp, 1), 0);
}

// The pixel value is the box-filtered average over the pixel's footprint
// [x-0.5, x+0.5) x [y-0.5, y+0.5): evaluate the closed form on an 8x8 sub-pixel grid.
// `f(px, py, value)` returns false when the point is not usable (the pixel is skipped).
template <class F>
bool box_average(double x, double y, F&& f, double& mean) {
  const int S = 8;
  double sum = 0;
  for (int i = 0; i < S; ++i)
    for (int j = 0; j < S; ++j) {
      double v;
      if (!f(x - 0.5 + (i + 0.5) / S, y - 0.5 + (j + 0.5) / S, v)) return false;
      sum += v;
    }
  mean = sum / (S * S);
  return true;
}

// Closed-form radiance of the Lambertian plane y = 0 (|x|, |z| < 0.95 m) of albedo rho under
// a point lamp, seen through continuous pixel (px, py): we intersect the ray ourselves.
auto plane_truth(const PinholeCamera& cam, const Lamp& lamp, double rho) {
  return [&cam, lamp, rho](double px, double py, double& v) {
    Vec3 eye = cam.center(), d = cam.ray_direction(px, py);
    Vec3 p = eye + (-eye.y / d.y) * d;
    if (std::abs(p.x) > 0.95 || std::abs(p.z) > 0.95) return false;
    Vec3 to_lamp = lamp.position - p;
    double d2 = glm::dot(to_lamp, to_lamp);
    v = rho / kPi * lamp.intensity * (to_lamp.y / std::sqrt(d2)) / d2;
    return true;
  };
}

// Relative error of an image against a closed form per pixel and channel, box-filtered
// (radiance(c) is box_average's function for channel c); pixels it skips do not count.
struct RelativeError {
  double max = 0, sum = 0;
  int n = 0;
  double mean() const { return n ? sum / n : 0; }
};
template <class Radiance>
RelativeError relative_error(const Image& img, Radiance&& radiance) {
  RelativeError e;
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x)
      for (int c = 0; c < 3; ++c) {
        double expected;
        if (!box_average(x, y, radiance(c), expected)) continue;
        const double rel = std::abs(img.rgb[3 * (size_t(y) * img.width + x) + c] - expected) / expected;
        e.max = std::max(e.max, rel);
        e.sum += rel;
        ++e.n;
      }
  return e;
}

}  // namespace

// A vertex normal of zero length (or NaN) has no direction to shade with: refused, naming the
// mesh and the vertex.
TEST(Scene, AZeroOrNonFiniteVertexNormalIsAClearError) {
  for (const float bad : {0.0f, std::nanf("")}) {
    Mesh m = test::plane_mesh(1.0);
    m.normals[2] = {bad, bad, bad};
    try {
      test::single_mesh_scene(m, MaterialField::lambert(Vec3(0.5), "grey"));
      ADD_FAILURE() << "accepted a normal of " << bad;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("mesh \"plane\": normal 2 has zero length or is not finite"), std::string::npos)
          << e.what();
    }
  }
}

// A Lambertian plane of albedo rho under a point lamp of intensity I has radiance
// rho/pi * I cos(theta) / d^2 everywhere (no other light path exists).
TEST(Radiometry, LambertPlaneUnderPointLamp) {
  const double rho = 0.5;
  auto scene = test::single_mesh_scene(test::plane_mesh(2.0), MaterialField::lambert(Vec3(rho), "lambert"));
  // f = 200 px: a pixel covers ~3 mm of the plane, small against the ~0.3 m scale on
  // which the irradiance varies, so 16 stratified samples converge the box filter.
  PinholeCamera cam = PinholeCamera::look_at(small_intrinsics(64, 48, 200), {0, 0.6, 0.3}, {0, 0, 0});
  Lamp lamp{{0.1, 0.4, -0.05}, 2.0, 0.0};
  ViewResult r = render(*scene, cam, lamp, {.spp = 16, .max_depth = 4, .seed = 3});
  auto radiance = plane_truth(cam, lamp, rho);
  const RelativeError e = relative_error(r.images[0], [&](int) { return radiance; });
  ASSERT_GT(e.n, 6000);
  EXPECT_LT(e.max, 5e-3);
  EXPECT_LT(e.mean(), 5e-4);
}

// The microfacet family (glTF's pbrMetallicRoughness as CIDER_microfacet) on the same plane:
// radiance f_r(wi, wo) I cos(theta_i) / d^2, with f_r from cider::Microfacet's formula, within
// 0.5% at every pixel, a highlight in view; the direct-light path (max_depth 1) and the
// general path agree with it.
TEST(Radiometry, MicrofacetPlaneUnderPointLamp) {
  const Microfacet mf{Vec3(0.3, 0.2, 0.1), Vec3(0.04, 0.5, 0.9), 0.3};
  auto scene = test::single_mesh_scene(test::plane_mesh(2.0),
                                       MaterialField::from_microfacet_json(nlohmann::json::object(), mf, "test"));
  PinholeCamera cam = PinholeCamera::look_at(small_intrinsics(64, 48, 200), {0, 0.6, 0.3}, {0, 0, 0});
  Lamp lamp{{0.05, 0.4, -0.25}, 2.0, 0.0};
  const Frame frame = Frame::from_normal({0, 1, 0});
  auto radiance = [&](int c) {
    return [&, c](double px, double py, double& v) {
      Vec3 eye = cam.center(), d = cam.ray_direction(px, py);
      Vec3 p = eye + (-eye.y / d.y) * d;
      if (std::abs(p.x) > 0.95 || std::abs(p.z) > 0.95) return false;
      Vec3 to_lamp = lamp.position - p;
      const double d2 = glm::dot(to_lamp, to_lamp);
      const Vec3 wi = frame.to_local(to_lamp / std::sqrt(d2)), wo = frame.to_local(glm::normalize(eye - p));
      v = mf.eval(wi, wo)[c] * lamp.intensity * wi.z / d2;
      return true;
    };
  };
  {  // the highlight is in view: the blue channel's closed form varies 4x or more over the image
    double peak = 0, low = 1e300;
    for (int y = 0; y < 48; ++y)
      for (int x = 0; x < 64; ++x) {
        double v;
        if (!box_average(x, y, radiance(2), v)) continue;
        peak = std::max(peak, v);
        low = std::min(low, v);
      }
    EXPECT_GT(peak, 4 * low);
  }
  for (int depth : {1, 3}) {
    ViewResult r = render(*scene, cam, lamp, {.spp = 64, .max_depth = depth, .seed = 3});
    const RelativeError e = relative_error(r.images[0], radiance);
    ASSERT_GT(e.n, 3 * 2000);
    EXPECT_LT(e.max, 5e-3) << "max_depth " << depth;
    EXPECT_LT(e.mean(), 5e-4) << "max_depth " << depth;
  }
}

// A lamp with a radius is a sphere of uniform radiance I/(pi r^2). A uniform sphere fully
// above a receiver's horizon gives exactly the irradiance of a point of intensity I at its
// centre, so the closed form above still holds: this checks light sampling and MIS.
TEST(Radiometry, SphericalLampMatchesPointIrradiance) {
  const double rho = 0.7;
  auto scene = test::single_mesh_scene(test::plane_mesh(2.0), MaterialField::lambert(Vec3(rho), "lambert"));
  PinholeCamera cam = PinholeCamera::look_at(small_intrinsics(48, 36, 40), {0, 0.6, 0.3}, {0, 0, 0});
  Lamp lamp{{0.05, 0.3, 0.0}, 1.5, 0.06};
  ViewResult r = render(*scene, cam, lamp, {.spp = 64, .max_depth = 1, .seed = 5});
  double sum_rel = 0, max_rel = 0;
  int n = 0;
  auto radiance = plane_truth(cam, lamp, rho);
  for (int y = 0; y < 36; ++y)
    for (int x = 0; x < 48; ++x) {
      double expected;
      if (!box_average(x, y, radiance, expected)) continue;
      double rel = (r.images[0].rgb[3 * (y * 48 + x) + 1] - expected) / expected;
      sum_rel += rel;
      max_rel = std::max(max_rel, std::abs(rel));
      ++n;
    }
  ASSERT_GT(n, 1000);
  EXPECT_LT(std::abs(sum_rel / n), 2e-3);  // unbiased on average
  EXPECT_LT(max_rel, 6e-2);                // per-pixel Monte Carlo noise at 64 spp (~1.2% rms)
}

// A Lambertian sphere under a point lamp: rho/pi I cos/d^2 with the sphere's true normal,
// zero on the far side. Pixels near the silhouette and the terminator are skipped.
TEST(Radiometry, LambertSphereUnderPointLamp) {
  const double rho = 0.6, R = 0.05;
  auto scene = test::single_mesh_scene(test::sphere_mesh(Vec3(0.0), R, 256, 512), MaterialField::lambert(Vec3(rho), "l"));
  PinholeCamera cam = PinholeCamera::look_at(small_intrinsics(64, 64, 350), {0, 0.1, 0.5}, {0, 0, 0});
  Lamp lamp{{0.4, 0.3, 0.3}, 1.0, 0.0};
  ViewResult r = render(*scene, cam, lamp, {.spp = 64, .max_depth = 1, .seed = 1});
  double max_rel = 0;
  int n = 0, dark = 0;
  // Analytic ray-sphere intersection; a point is usable away from the silhouette and the
  // terminator, and a pixel only if its whole footprint is usable and on one side of it.
  int side = 0;
  auto radiance = [&](double px, double py, double& v) {
    Vec3 o = cam.center(), d = cam.ray_direction(px, py);
    double b = glm::dot(o, d), c = glm::dot(o, o) - R * R, disc = b * b - c;
    if (disc < 0) return false;
    Vec3 p = o + (-b - std::sqrt(disc)) * d;
    Vec3 nrm = p / R, l = lamp.position - p;
    double d2 = glm::dot(l, l), cos_t = glm::dot(nrm, l) / std::sqrt(d2);
    if (glm::dot(nrm, -d) < 0.3 || std::abs(cos_t) < 0.15) return false;
    int s = cos_t > 0 ? 1 : -1;
    if (side != 0 && s != side) return false;
    side = s;
    v = cos_t > 0 ? rho / kPi * lamp.intensity * cos_t / d2 : 0.0;
    return true;
  };
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      double expected;
      side = 0;
      if (!box_average(x, y, radiance, expected)) continue;
      double value = r.images[0].rgb[3 * (y * 64 + x)];
      if (side < 0) {
        EXPECT_EQ(value, 0.0f);
        ++dark;
        continue;
      }
      max_rel = std::max(max_rel, std::abs(value - expected) / expected);
      ++n;
    }
  ASSERT_GT(n, 500);
  ASSERT_GT(dark, 50);
  EXPECT_LT(max_rel, 5e-3);
}

// The shadow terminator of a smooth-shaded mesh: a 256 x 128 UV sphere lit from the side,
// seen head-on at its terminator (zoomed: a facet spans ~15 pixels). The shading normal says
// a point near the terminator is lit where its flat facet is already shadowed by the next
// one; the shadow rays leave from the point lifted onto the smooth surface the vertex normals
// describe (docs/decisions.md). Against the closed form with the sphere's true normal, by
// pixel band of cos_i: each band up to 0.02 gets its light (mean within 1%; from the facet,
// (0, 0.005] got 0.940 of it), and the lit part beyond is neither darkened nor brightened
// (within 0.2%).
TEST(Radiometry, SmoothShadedTerminatorGetsItsLight) {
  const double rho = 0.6, R = 0.05;
  auto scene = test::single_mesh_scene(test::sphere_mesh(Vec3(0.0), R, 128, 256), MaterialField::lambert(Vec3(rho), "l"));
  // The lamp 45 deg above the equator's plane, so that the terminator crosses the facets
  // obliquely and falls at every place within them.
  const Vec3 to_lamp = glm::normalize(Vec3(1, 1, 0));
  const Lamp lamp{0.5 * to_lamp, 1.0, 0.0};
  // On the terminator n.(L - p) = 0, i.e. n.to_lamp = R / 0.5: look at it along its normal.
  const Vec3 nt = 0.1 * to_lamp + std::sqrt(1 - 0.01) * Vec3(0, 0, 1);
  const int W = 160, H = 48;
  const PinholeCamera cam =
      PinholeCamera::look_at({W, H, 4800, 4800, 40, (H - 1) / 2.0}, R * nt + 0.4 * nt, R * nt, {0, 1, 0});
  ViewResult r = render(*scene, cam, lamp, {.spp = 64, .max_depth = 1, .seed = 1});
  struct Band {
    double lo, hi, rendered = 0, expected = 0;
    int pixels = 0;
  };
  std::vector<Band> bands{{0.0, 0.005}, {0.005, 0.01}, {0.01, 0.02}, {0.0, 0.02}, {0.02, 0.05}, {0.05, 0.15}};
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      double cos_lo = 2, cos_hi = -2, expected;
      auto radiance = [&](double px, double py, double& v) {
        const Vec3 o = cam.center(), d = cam.ray_direction(px, py);
        const double b = glm::dot(o, d), c = glm::dot(o, o) - R * R, disc = b * b - c;
        if (disc < 0) return false;
        const Vec3 p = o + (-b - std::sqrt(disc)) * d, l = lamp.position - p;
        const double d2 = glm::dot(l, l), cos_i = glm::dot(p / R, l) / std::sqrt(d2);
        cos_lo = std::min(cos_lo, cos_i);
        cos_hi = std::max(cos_hi, cos_i);
        v = rho / kPi * lamp.intensity * std::max(0.0, cos_i) / d2;
        return true;
      };
      if (!box_average(x, y, radiance, expected)) continue;
      for (Band& band : bands)
        if (cos_lo > band.lo && cos_hi <= band.hi) {
          band.rendered += r.images[0].rgb[3 * (y * W + x)];
          band.expected += expected;
          ++band.pixels;
        }
    }
  for (const Band& band : bands) {
    ASSERT_GT(band.pixels, 50) << "cos_i in (" << band.lo << ", " << band.hi << "]";
    const double ratio = band.rendered / band.expected;
    std::printf("cos_i in (%.3f, %.3f]: %d pixels, rendered / closed form %.4f\n", band.lo, band.hi, band.pixels, ratio);
    EXPECT_NEAR(ratio, 1.0, band.hi <= 0.02 ? 0.01 : 0.002) << "cos_i in (" << band.lo << ", " << band.hi << "]";
  }
}

// Inside a closed Lambertian sphere with a point lamp at its centre the radiosity is
// uniform: L = rho/pi * I/R^2 * (1 + rho + ... + rho^(d-1)) with d bounces, and
// rho/pi * I/R^2 / (1 - rho) without a bound (Russian roulette must stay unbiased).
TEST(Radiometry, InterreflectionInsideASphere) {
  const double rho = 0.5, R = 1.0;
  auto scene = test::single_mesh_scene(test::sphere_mesh(Vec3(0.0), R, 128, 256), MaterialField::lambert(Vec3(rho), "l"));
  PinholeCamera cam = PinholeCamera::look_at(small_intrinsics(48, 48, 30), {0, 0, -0.3}, {0, 0.1, 1});
  Lamp lamp{{0, 0, 0}, 1.0, 0.0};
  const double direct = rho / kPi * lamp.intensity / (R * R);
  for (int depth : {1, 2, 3, 200}) {
    ViewResult r = render(*scene, cam, lamp, {.spp = 32, .max_depth = depth, .rr_start_depth = 3, .seed = 7});
    double expected = depth == 200 ? direct / (1 - rho) : direct * (1 - std::pow(rho, depth)) / (1 - rho);
    double sum = 0;
    for (float v : r.images[0].rgb) sum += v;
    double mean = sum / r.images[0].rgb.size();
    EXPECT_NEAR(mean / expected, 1.0, depth == 1 ? 2e-3 : 1e-2) << "max_depth " << depth;
  }
}

// Two sphere lamps at the centre of a closed Lambertian sphere (radius R, albedo rho), each
// in its own image: the wall's radiance is rho/pi I/R^2 (a sphere lamp above the horizon
// irradiates like a point) times sum_{k<d} (rho (1 - a^2/R^2))^k, since a fraction a^2/R^2
// of the cosine-weighted directions from the wall reaches the lamp of radius a (its emission,
// MIS-weighted, instead of the wall behind it). The lamps share their paths: a ray that hits
// the large lamp ends that lamp's estimate only, the small lamp's goes on to the wall.
TEST(Radiometry, InterreflectionAroundSphereLamps) {
  const double rho = 0.5, R = 1.0;
  auto scene = test::single_mesh_scene(test::sphere_mesh(Vec3(0.0), R, 128, 256), MaterialField::lambert(Vec3(rho), "l"));
  PinholeCamera cam = PinholeCamera::look_at(small_intrinsics(48, 48, 30), {0, 0, -0.6}, {0, 0.1, 1});
  const std::vector<Lamp> lamps{{{0, 0, 0}, 1.0, 0.25}, {{0, 0, 0}, 1.0, 0.05}};
  const double direct = rho / kPi * 1.0 / (R * R);
  for (int depth : {3, 200}) {
    const ViewResult r =
        Integrator(*scene, {.spp = 32, .max_depth = depth, .rr_start_depth = 3, .seed = 7}).render_view(cam, lamps, 0);
    for (size_t l = 0; l < lamps.size(); ++l) {
      const double q = rho * (1 - lamps[l].radius * lamps[l].radius / (R * R));
      const double expected = direct * (depth == 200 ? 1 / (1 - q) : (1 - std::pow(q, depth)) / (1 - q));
      double sum = 0;
      for (float v : r.images[l].rgb) sum += v;
      EXPECT_NEAR(sum / r.images[l].rgb.size() / expected, 1.0, 1e-2) << "max_depth " << depth << " lamp " << l;
    }
  }
}

// Every rig camera looks at the rig centre, which therefore projects onto the principal
// point; ray_direction inverts project.
TEST(Projection, RigCamerasProjectKnownPoints) {
  Rig rig = Rig::load("scenes/rig_default.json");
  for (int t = 0; t < int(rig.turntable_angles.size()); ++t)
    for (int c = 0; c < int(rig.camera_elevations.size()); ++c) {
      PinholeCamera cam = rig.camera(t, c);
      auto uv = cam.project({0, rig.center_height, 0});
      ASSERT_TRUE(uv);
      EXPECT_NEAR(uv->x, rig.intrinsics.cx, 1e-9);
      EXPECT_NEAR(uv->y, rig.intrinsics.cy, 1e-9);
      // Distance from the centre is the arc radius; the camera stays upright (world +Y
      // projects upwards in the image, i.e. to smaller v).
      EXPECT_NEAR(glm::length(cam.center() - Vec3(0, rig.center_height, 0)), rig.camera_radius, 1e-12);
      auto up = cam.project({0, rig.center_height + 0.01, 0});
      EXPECT_LT(up->y, uv->y);
      for (Vec2 px : {Vec2{0, 0}, Vec2{319, 239}, Vec2{100.25, 30.75}}) {
        Vec3 X = cam.center() + 0.37 * cam.ray_direction(px.x, px.y);
        auto back = cam.project(X);
        EXPECT_NEAR(back->x, px.x, 1e-9);
        EXPECT_NEAR(back->y, px.y, 1e-9);
      }
    }
  // Turning the turntable by +90 degrees moves the camera, seen from the object, by -90
  // degrees about +Y: from +Z (azimuth 0) to -X.
  PinholeCamera c0 = rig.camera(0, 0), c1 = rig.camera(1, 0);
  EXPECT_GT(c0.center().z, 0.4);
  EXPECT_LT(c1.center().x, -0.4);
}

// A rendered ball's mask centroid sits on the projection of its centre: a 0.5 px slip in
// the pixel-centre convention would show here.
TEST(Projection, RenderedBallCentroidMatchesProjection) {
  const double r_ball = 0.015;
  Vec3 centre{0.03, 0.07, -0.02};
  auto scene = test::single_mesh_scene(test::sphere_mesh(centre, r_ball, 128, 256), MaterialField::lambert(Vec3(0.5), "l"));
  Rig rig = Rig::load("scenes/rig_default.json");
  for (int c : {0, 3, 5}) {
    PinholeCamera cam = rig.camera(1, c);
    ViewResult r = render(*scene, cam, {{0, 1, 0}, 1, 0}, {.spp = 1});
    double sx = 0, sy = 0, n = 0;
    for (int y = 0; y < cam.K.height; ++y)
      for (int x = 0; x < cam.K.width; ++x)
        if (r.truth.mask[y * cam.K.width + x] > 0) {
          sx += x;
          sy += y;
          n += 1;
        }
    ASSERT_GT(n, 100);
    // Expected: area centroid of the ball's outline, i.e. of its limb circle (the tangent
    // points seen from the camera) projected with the pinhole formula.
    Vec3 e = centre - cam.center();
    double D = glm::length(e);
    e /= D;
    Frame f = Frame::from_normal(e);
    Vec3 limb_c = centre - (r_ball * r_ball / D) * e;
    double limb_r = r_ball * std::sqrt(1 - r_ball * r_ball / (D * D));
    double A = 0, cx = 0, cy = 0;
    const int K = 2000;
    for (int k = 0; k < K; ++k) {
      double a0 = 2 * kPi * k / K, a1 = 2 * kPi * (k + 1) / K;
      Vec2 p0 = *cam.project(limb_c + limb_r * (std::cos(a0) * f.t + std::sin(a0) * f.b));
      Vec2 p1 = *cam.project(limb_c + limb_r * (std::cos(a1) * f.t + std::sin(a1) * f.b));
      double cr = p0.x * p1.y - p1.x * p0.y;
      A += cr;
      cx += (p0.x + p1.x) * cr;
      cy += (p0.y + p1.y) * cr;
    }
    Vec2 p{cx / (3 * A), cy / (3 * A)};
    EXPECT_NEAR(sx / n, p.x, 0.05) << "camera " << c;
    EXPECT_NEAR(sy / n, p.y, 0.05) << "camera " << c;
  }
}

// The default capture's path (point lamps, direct lighting: the vectorised kernel) is
// also bit-identical across thread counts, and equals the general path shader within
// the kernel's rounding (libmvec exp/log, <= 4 ulp).
TEST(Determinism, DirectLightingKernelIsThreadIndependentAndMatchesTheGeneralPath) {
  auto scene = Scene::load_gltf("scenes/figurine.gltf");
  Rig rig = Rig::load("scenes/rig_default.json");
  PinholeCamera cam = rig.camera(0, 1);
  cam.K = {80, 60, 212.5, 212.5, 39.5, 29.5};
  std::vector<Lamp> lamps = rig.lamps(0);
  RenderSettings rs{.spp = 4, .max_depth = 1, .seed = 8, .tile_size = 8};
  Integrator integ(*scene, rs);
  ViewResult a, b;
  tbb::task_arena(1).execute([&] { a = integ.render_view(cam, lamps, 2); });
  tbb::task_arena(2).execute([&] { b = integ.render_view(cam, lamps, 2); });
  // The general path: a lamp of radius 1e-9 m is a point for all practical purposes but
  // takes the sphere-sampling code path.
  std::vector<Lamp> tiny = lamps;
  for (Lamp& l : tiny) l.radius = 1e-9;
  ViewResult c = integ.render_view(cam, tiny, 2);
  double energy = 0;
  int compared = 0, differ = 0;
  for (size_t l = 0; l < lamps.size(); ++l) {
    ASSERT_EQ(0, std::memcmp(a.images[l].rgb.data(), b.images[l].rgb.data(), a.images[l].rgb.size() * sizeof(float)));
    for (size_t i = 0; i < a.images[l].rgb.size(); ++i) {
      double x = a.images[l].rgb[i], y = c.images[l].rgb[i];
      energy += x;
      if (std::max(x, y) <= 1e-4) continue;
      ++compared;
      if (std::abs(x - y) > 1e-5 * std::max(x, y)) {
        ++differ;
        if (std::getenv("CIDER_VERBOSE")) std::printf("lamp %zu value %zu: %g vs %g\n", l, i, x, y);
      }
    }
  }
  EXPECT_GT(energy, 0.0);
  EXPECT_GT(compared, 10000);
  EXPECT_LE(differ, compared / 1000);
}

namespace {
// The figurine seen by rig camera (0, camera) at 80 x 60, under turntable 0's first n lamps,
// each a sphere of `radius`.
struct SmallView {
  std::unique_ptr<Scene> scene;
  PinholeCamera cam;
  std::vector<Lamp> lamps;
};
SmallView small_figurine_view(int camera, size_t n_lamps, double radius) {
  SmallView v{Scene::load_gltf("scenes/figurine.gltf"), {}, {}};
  const Rig rig = Rig::load("scenes/rig_default.json");
  v.cam = rig.camera(0, camera);
  v.cam.K = {80, 60, 212.5, 212.5, 39.5, 29.5};
  v.lamps = rig.lamps(0);
  v.lamps.resize(n_lamps);
  for (Lamp& l : v.lamps) l.radius = radius;
  return v;
}
}  // namespace

// Same seed, different thread counts: bit-identical images (all estimator paths on).
TEST(Determinism, ImagesIdenticalForOneAndTwoThreads) {
  auto [scene, cam, lamps] = small_figurine_view(2, 3, 0.01);
  RenderSettings rs{.spp = 4, .max_depth = 4, .rr_start_depth = 2, .seed = 42, .tile_size = 8};
  Integrator integ(*scene, rs);
  ViewResult a, b;
  tbb::task_arena(1).execute([&] { a = integ.render_view(cam, lamps, 5); });
  tbb::task_arena(2).execute([&] { b = integ.render_view(cam, lamps, 5); });
  ASSERT_EQ(a.images.size(), 3u);
  double energy = 0;
  for (size_t l = 0; l < 3; ++l) {
    ASSERT_EQ(a.images[l].rgb.size(), b.images[l].rgb.size());
    EXPECT_EQ(0, std::memcmp(a.images[l].rgb.data(), b.images[l].rgb.data(), a.images[l].rgb.size() * sizeof(float)));
    for (float v : a.images[l].rgb) energy += v;
  }
  EXPECT_GT(energy, 0.0);  // the images are not trivially black
  EXPECT_EQ(a.rays.total(), b.rays.total());
  // A different seed changes the noise.
  RenderSettings rs2 = rs;
  rs2.seed = 43;
  ViewResult c = Integrator(*scene, rs2).render_view(cam, lamps, 5);
  EXPECT_NE(0, std::memcmp(a.images[0].rgb.data(), c.images[0].rgb.data(), a.images[0].rgb.size() * sizeof(float)));
}

// The general path serves every lamp from one path per pixel sample; each (path, lamp) pair
// draws from its own stream. So moving lamps 0 and 1 leaves the images of lamps 2 and 3 bit
// for bit as they were (InterreflectionAroundSphereLamps checks that one lamp's estimate
// ending leaves the others').
TEST(Determinism, GeneralPathLampImagesDoNotDependOnTheOtherLamps) {
  auto [scene, cam, lamps] = small_figurine_view(2, 4, 0.2);
  RenderSettings rs{.spp = 4, .max_depth = 3, .rr_start_depth = 2, .seed = 9, .tile_size = 8};
  Integrator integ(*scene, rs);
  const ViewResult a = integ.render_view(cam, lamps, 4);
  std::vector<Lamp> moved = lamps;
  moved[0].position += Vec3(0.05, 0.1, 0.0);
  moved[1].radius = 0.1;
  const ViewResult b = integ.render_view(cam, moved, 4);
  for (size_t l = 2; l < 4; ++l)
    EXPECT_EQ(0, std::memcmp(a.images[l].rgb.data(), b.images[l].rgb.data(), a.images[l].rgb.size() * sizeof(float)))
        << "lamp " << l;
  EXPECT_NE(0, std::memcmp(a.images[0].rgb.data(), b.images[0].rgb.data(), a.images[0].rgb.size() * sizeof(float)));
  double energy = 0;
  for (float v : a.images[2].rgb) energy += v;
  EXPECT_GT(energy, 0.0);
}

// The ray log the render bench replays: every ray the renderer counted, grouped into the
// Embree streams it cast (a stream per tile's camera rays, per lamp's shadow rays, per
// depth's bounces), and the streamed replay answering each ray as one call per ray does.
TEST(RayLog, ReplaysInStreamsAnswerAsOneCallPerRay) {
  auto [scene, cam, lamps] = small_figurine_view(1, 6, 0.005);
  RenderSettings rs{.spp = 4, .max_depth = 3, .seed = 3, .tile_size = 8};
  Integrator integ(*scene, rs);
  RayLog log;
  const ViewResult v = integ.render_view(cam, lamps, 1, &log);
  ASSERT_EQ(log.size(), v.rays.total());
  size_t streams = 0;
  for (const auto& tile : log.tiles) {
    ASSERT_FALSE(tile.empty());
    EXPECT_TRUE(tile.front().stream_start);
    for (const RecordedRay& r : tile) streams += r.stream_start;
  }
  EXPECT_LT(streams * 20, log.size());  // streams, not single calls
  const uint64_t one = replay_rays(*scene, log, ReplayCalls::one_per_ray);
  const uint64_t streamed = replay_rays(*scene, log, ReplayCalls::renderer_streams);
  EXPECT_EQ(one, streamed);
  EXPECT_GT(one, v.rays.camera / 4);  // the figurine fills part of the frame; some shadow rays are blocked
  EXPECT_LT(one, log.size());
}

namespace {
// A reflectance that depends on the point (albedo from the position, a lobe, a tilted normal):
// what the evaluation's texel maps do.
struct TestOverride : ReflectanceOverride {
  double scale = 1, tilt = 0;
  bool microfacet = false;
  void shade(const SurfacePoint& sp, Reflectance& out, Frame& shading) const override {
    Lafortune brdf;
    brdf.rho_d = Vec3(0.2 + 0.1 * std::sin(40 * sp.p.x), 0.3, 0.4) * scale;
    brdf.lobe_count = 1;
    brdf.lobes[0] = {-0.9 * scale, -0.9 * scale, 0.9, 20.0 * scale};
    out = Reflectance::of(brdf);
    if (microfacet) out = Reflectance::of(Microfacet{brdf.rho_d, Vec3(0.04, 0.05, 0.06), 0.2 * scale});
    if (tilt != 0) shading = Frame::from_normal(glm::normalize(shading.n + tilt * shading.t));
  }
};
}  // namespace

// Several texel maps from one geometry pass (the evaluation's re-render): every image
// bit-identical to a separate render of each map, on the direct-light kernel and on the
// general path (area lamps, bounces); the shared pass casts fewer rays.
TEST(Determinism, SharedRaysRenderEachReflectanceAsAlone) {
  auto scene = Scene::load_gltf("scenes/figurine.gltf");
  Rig rig = Rig::load("scenes/rig_default.json");
  PinholeCamera cam = rig.camera(0, 1);
  cam.K = {80, 60, 212.5, 212.5, 39.5, 29.5};
  TestOverride a, b, c, d;
  b.scale = 0.7;
  c.tilt = 0.3;
  d.microfacet = true;  // shaded outside the vectorised Lafortune kernel
  std::vector<const ReflectanceOverride*> maps{&a, &b, &c, &d};
  for (bool general : {false, true}) {
    std::vector<Lamp> lamps = rig.lamps(0);
    lamps.resize(4);
    RenderSettings rs{.spp = 4, .max_depth = 1, .seed = 8, .tile_size = 8};
    if (general) {
      for (Lamp& l : lamps) l.radius = 0.01;
      rs.max_depth = 3;
    }
    std::vector<ViewResult> shared(4);
    std::vector<ViewResult*> outs{&shared[0], &shared[1], &shared[2], &shared[3]};
    Integrator(*scene, rs, maps).render_views(cam, lamps, 3, outs);
    uint64_t separate_rays = 0;
    for (size_t m = 0; m < maps.size(); ++m) {
      ViewResult alone = Integrator(*scene, rs, maps[m]).render_view(cam, lamps, 3);
      separate_rays += alone.rays.total();
      double energy = 0;
      for (size_t l = 0; l < lamps.size(); ++l) {
        ASSERT_EQ(0, std::memcmp(alone.images[l].rgb.data(), shared[m].images[l].rgb.data(),
                                 alone.images[l].rgb.size() * sizeof(float)))
            << "reflectance " << m << " lamp " << l << (general ? " (general path)" : "");
        for (float v : alone.images[l].rgb) energy += v;
      }
      EXPECT_GT(energy, 0.0);
    }
    if (!general) {
      EXPECT_LT(shared[0].rays.total() * 2, separate_rays);  // camera and shadow rays once
    }
  }
  EXPECT_THROW(Integrator(*scene, RenderSettings{}, std::vector<const ReflectanceOverride*>{&a, nullptr}),
               std::invalid_argument);
}
