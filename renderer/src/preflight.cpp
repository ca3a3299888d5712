#include "cider/preflight.h"

#include <unordered_set>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>

#include "cider/error.h"
#include "cider/rng.h"

namespace cider {
namespace {

std::string percent(double f) {
  char b[32];
  std::snprintf(b, sizeof b, "%.1f%%", 100 * f);
  return b;
}

// Whether p is inside the object: rays in 14 directions (the axes and the cube's diagonals)
// all but one meet the surface, and all but one of those meet it from the same side of the
// triangles' winding (inside a closed mesh every ray leaves through it, through the faces'
// backs if they are wound outward, their fronts if inward; from outside, at most about half
// the rays meet a convex object).
bool inside_object(const Scene& scene, const Vec3& p) {
  int hits = 0, back = 0;
  for (int k = 0; k < 14; ++k) {
    Vec3 d(0.0);
    if (k < 6) d[k / 2] = (k % 2) ? -1 : 1;
    else d = glm::normalize(Vec3((k & 1) ? 1 : -1, (k & 2) ? 1 : -1, (k & 4) ? 1 : -1));
    const auto hit = scene.intersect(p, d);
    if (!hit) continue;
    ++hits;
    const Mesh& m = scene.meshes()[size_t(hit->surface_id)];
    const size_t t = size_t(hit->prim_id);
    const Vec3 a(m.positions[m.indices[3 * t]]), b(m.positions[m.indices[3 * t + 1]]), c(m.positions[m.indices[3 * t + 2]]);
    if (glm::dot(glm::cross(b - a, c - a), d) > 0) ++back;
  }
  return hits >= 13 && std::max(back, hits - back) >= hits - 1;
}

}  // namespace

AlbedoPeak max_directional_albedo(const Lafortune& brdf, int samples) {
  AlbedoPeak peak;
  const double kDeg = std::numbers::pi / 180;
  for (double theta : {0.0, 30.0, 60.0, 75.0, 85.0})
    for (double phi : {0.0, 90.0}) {
      const Vec3 wo(std::sin(theta * kDeg) * std::cos(phi * kDeg), std::sin(theta * kDeg) * std::sin(phi * kDeg),
                    std::cos(theta * kDeg));
      const Lafortune::Strategy st = brdf.strategy(wo);
      Vec3 sum(0.0);
      Rng rng(hash_ids({0x616c6265646full, uint64_t(theta), uint64_t(phi)}));
      for (int s = 0; s < samples; ++s) {
        // Stratified in the first dimension: the estimate converges quickly for every lobe.
        const double u1 = (s + rng.uniform()) / samples;
        auto b = brdf.sample(st, wo, rng.uniform(), u1, rng.uniform());
        if (b && b->pdf > 0) sum += b->f * (b->wi.z / b->pdf);
      }
      const double a = std::max({sum.x, sum.y, sum.z}) / samples;
      if (a > peak.albedo) peak = {a, theta};
    }
  return peak;
}

std::vector<std::string> preflight(const Scene& scene, const Rig& rig, const std::string& scene_path) {
  std::vector<std::string> warnings;
  // Degenerate triangles.
  size_t triangles = 0, degenerate = 0;
  double total_area = 0;
  for (const Mesh& m : scene.meshes())
    for (size_t t = 0; t < m.triangle_count(); ++t) {
      const Vec3 a(m.positions[m.indices[3 * t]]), b(m.positions[m.indices[3 * t + 1]]), c(m.positions[m.indices[3 * t + 2]]);
      const double area = 0.5 * glm::length(glm::cross(b - a, c - a));
      ++triangles;
      if (!(area > 0)) ++degenerate;
      else total_area += area;
    }
  if (degenerate == triangles)
    throw Error(scene_path, "every one of its " + std::to_string(triangles) + " triangles is degenerate (zero area): nothing can be rendered");
  if (degenerate)
    warnings.push_back(std::to_string(degenerate) + " of " + std::to_string(triangles) +
                       " triangles are degenerate (zero area) and are never hit");

  // What each view sees of the object: ~20,000 points spread uniformly over its surface
  // (seeded), projected into every view.
  std::vector<Vec3> points;
  constexpr double kPoints = 20000;
  Rng rng(0x707265666c69ull);
  for (const Mesh& m : scene.meshes())
    for (size_t t = 0; t < m.triangle_count(); ++t) {
      const Vec3 a(m.positions[m.indices[3 * t]]), b(m.positions[m.indices[3 * t + 1]]), c(m.positions[m.indices[3 * t + 2]]);
      const double expected = kPoints * 0.5 * glm::length(glm::cross(b - a, c - a)) / total_area;
      int n = int(expected) + (rng.uniform() < expected - std::floor(expected) ? 1 : 0);
      for (; n > 0; --n) {
        double u = rng.uniform(), v = rng.uniform();
        if (u + v > 1) u = 1 - u, v = 1 - v;
        points.push_back(a + u * (b - a) + v * (c - a));
      }
    }
  const int n_cams = int(rig.camera_elevations.size());
  // A view in which the object covers fewer pixels than this (a 5 x 5 block) cannot be
  // resampled into texels: a tiny focal length, or a far or tiny object.
  constexpr size_t kFewPixels = 25;
  int blind = 0, cut = 0, worst_view = -1, tiny = 0, tiny_view = -1;
  size_t tiny_pixels = 0;
  double worst_outside = 0;
  std::string blind_list;
  for (int v = 0; v < rig.view_count(); ++v) {
    const PinholeCamera cam = rig.camera(v / n_cams, v % n_cams);
    size_t inside = 0, outside = 0;
    std::unordered_set<int64_t> covered;  // the pixels the object's points fall in
    for (const Vec3& p : points) {
      auto px = cam.project(p);
      const bool in = px && px->x >= -0.5 && px->x < cam.K.width - 0.5 && px->y >= -0.5 && px->y < cam.K.height - 0.5;
      ++(in ? inside : outside);
      if (in && covered.size() < kFewPixels)
        covered.insert(int64_t(std::lround(px->y)) * cam.K.width + int64_t(std::lround(px->x)));
    }
    if (inside > 0 && covered.size() < kFewPixels) {
      ++tiny;
      if (tiny_view < 0 || covered.size() < tiny_pixels) tiny_view = v, tiny_pixels = covered.size();
    }
    if (inside == 0) {
      ++blind;
      if (blind <= 5) blind_list += (blind_list.empty() ? "" : ", ") + std::to_string(v);
    } else if (outside > 0) {
      ++cut;
      const double f = double(outside) / double(inside + outside);
      if (f > worst_outside) {
        worst_outside = f;
        worst_view = v;
      }
    }
  }
  if (blind == rig.view_count())
    throw Error(scene_path, "no camera of the rig sees any part of the object (all of its surface projects outside every "
                            "image or behind the camera): check the object's size and position against the rig");
  if (blind)
    warnings.push_back(std::to_string(blind) + " of " + std::to_string(rig.view_count()) +
                       " views see nothing of the object (views " + blind_list + (blind > 5 ? ", ..." : "") + ")");
  if (tiny)
    warnings.push_back("in " + std::to_string(tiny) + " of " + std::to_string(rig.view_count()) +
                       " views the object covers fewer than " + std::to_string(kFewPixels) + " pixels (worst: view " +
                       std::to_string(tiny_view) + ", " + std::to_string(tiny_pixels) + " pixels; fx " +
                       cider::fmt(rig.intrinsics.fx) + ", fy " + cider::fmt(rig.intrinsics.fy) +
                       " px): too few to resample; check the focal length and the object's size");
  if (cut)
    warnings.push_back("in " + std::to_string(cut) + " of " + std::to_string(rig.view_count()) +
                       " views the object runs past the frame (worst: view " + std::to_string(worst_view) + ", " +
                       percent(worst_outside) + " of its surface outside the image); those parts get no samples there");

  // Lamps and cameras inside the object: their captures are black.
  {
    std::string lamps_inside, cams_inside;
    int n_lamps = 0, n_cams_inside = 0;
    const int turntables = int(rig.turntable_angles.size());
    for (int t = 0; t < turntables; ++t) {
      const std::vector<Lamp> lamps = rig.lamps(t);
      for (size_t l = 0; l < lamps.size(); ++l)
        if (inside_object(scene, lamps[l].position) && ++n_lamps <= 5)
          lamps_inside += (lamps_inside.empty() ? "" : ", ") + std::string("turntable ") + std::to_string(t) + " lamp " +
                          std::to_string(l);
      for (int c = 0; c < n_cams; ++c)
        if (inside_object(scene, rig.camera(t, c).center()) && ++n_cams_inside <= 5)
          cams_inside += (cams_inside.empty() ? "" : ", ") + std::string("view ") + std::to_string(t * n_cams + c);
    }
    if (n_lamps)
      warnings.push_back(std::to_string(n_lamps) + " lamp position(s) are inside the object (" + lamps_inside +
                         (n_lamps > 5 ? ", ..." : "") + "): their captures are black");
    if (n_cams_inside)
      warnings.push_back(std::to_string(n_cams_inside) + " camera(s) are inside the object (" + cams_inside +
                         (n_cams_inside > 5 ? ", ..." : "") + "): their views see its inside");
  }
  // Training views: a rig whose every capture is held out leaves nothing to fit.
  {
    bool training = false;
    for (int t = 0; t < int(rig.turntable_angles.size()) && !training; ++t)
      for (int c = 0; c < n_cams && !training; ++c)
        for (int a = 0; a < int(rig.arm_angles.size()) && !training; ++a)
          for (int l = 0; l < int(rig.lamp_elevations.size()) && !training; ++l)
            training = !rig.is_held_out({t, c, a, l});
    if (!training && rig.capture_count() > 0)
      warnings.push_back("every capture is held out (the rig's held_out rules): no training view is left to fit");
  }

  // Energy: a BRDF that reflects more than it receives in some direction.
  for (const MaterialField& f : scene.materials()) {
    if (f.plastic) continue;
    std::vector<std::pair<const char*, const Lafortune*>> brdfs{{"base", &f.base}};
    if (f.type != FieldType::Constant) brdfs.push_back({"alt", &f.alt});
    for (const auto& [which, brdf] : brdfs) {
      const AlbedoPeak a = max_directional_albedo(*brdf);
      if (a.albedo > 1.01) {  // the estimate's own error is ~0.1% at 4096 samples
        char b[64];
        std::snprintf(b, sizeof b, "%.3f at theta = %.0f deg", a.albedo, a.theta_deg);
        warnings.push_back("material \"" + f.name + "\" (" + which + ") reflects more energy than it receives: "
                           "directional albedo " + b + " (a physically plausible BRDF stays at or below 1)");
      }
    }
  }
  return warnings;
}

}  // namespace cider
