#include "cider/fit/synthetic.h"

#include <cmath>
#include <numbers>

#include "cider/rng.h"

namespace cider::fit {
namespace {
constexpr double kPi = std::numbers::pi;
using V = std::array<double, 3>;
V sub(V a, V b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
double dot(V a, V b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
V cross(V a, V b) { return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]}; }
V normalize(V a) {
  double l = std::sqrt(dot(a, a));
  return {a[0] / l, a[1] / l, a[2] / l};
}
V rotate_y(V v, double a) {
  double c = std::cos(a), s = std::sin(a);
  return {c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]};
}
V arc(double radius, double azimuth, double elevation, double h) {
  return {radius * std::sin(azimuth) * std::cos(elevation), h + radius * std::sin(elevation),
          radius * std::cos(azimuth) * std::cos(elevation)};
}
LafortuneLobe phong_like(double albedo, double n) {
  double c = std::pow(albedo * (n + 2) / (2 * kPi), 1.0 / n);
  return {-c, -c, c, n};
}
}  // namespace

std::vector<std::array<double, 6>> rig_like_directions(const V& p, const V& normal, const V& tangent, double min_cos) {
  const double deg = kPi / 180, h = 0.05;
  const double cams[6] = {5, 20, 35, 50, 65, 80}, arms[4] = {45, 135, 225, 315};
  V n = normalize(normal);
  V t = normalize(sub(tangent, {n[0] * dot(tangent, n), n[1] * dot(tangent, n), n[2] * dot(tangent, n)}));
  V b = cross(n, t);
  std::vector<std::array<double, 6>> out;
  for (int tt = 0; tt < 4; ++tt) {
    double turn = -tt * 90 * deg;
    for (double ce : cams) {
      V wo = normalize(sub(rotate_y(arc(0.5, 0, ce * deg, h), turn), p));
      V wo_l = {dot(wo, t), dot(wo, b), dot(wo, n)};
      if (wo_l[2] < min_cos) continue;
      for (double a : arms)
        for (int l = 0; l < 11; ++l) {
          V wi = normalize(sub(rotate_y(arc(0.6, a * deg, 8.0 * l * deg, h), turn), p));
          V wi_l = {dot(wi, t), dot(wi, b), dot(wi, n)};
          if (wi_l[2] < min_cos) continue;
          out.push_back({wi_l[0], wi_l[1], wi_l[2], wo_l[0], wo_l[1], wo_l[2]});
        }
    }
  }
  return out;
}

TexelData synthesize(const Params& truth, const std::vector<std::array<double, 6>>& dirs, double noise_sigma,
                     uint64_t seed, uint64_t id) {
  TexelData t;
  t.id = id;
  t.reserve(dirs.size());
  Rng rng(hash_ids({seed, id}));
  for (const auto& d : dirs) {
    auto f = predict_sample(truth, &d[0], &d[3]);  // as the resampler would measure it
    double rgb[3];
    for (int c = 0; c < 3; ++c) {
      double noise = 0;
      if (noise_sigma > 0) noise = rng.normal();
      rgb[c] = f[c] * (1 + noise_sigma * noise);
    }
    t.add(&d[0], &d[3], rgb);
    t.sigma.push_back(noise_sigma * (std::abs(f[0]) + std::abs(f[1]) + std::abs(f[2])) / 3);  // the noise's, per channel mean
  }
  return t;
}

Params ceramic_truth(double w) {
  // Celadon and iron-brown glazes of the bundled figurine (scenes/make_scenes.cpp).
  const double rho_a[3] = {0.42, 0.55, 0.45}, rho_b[3] = {0.35, 0.20, 0.10};
  LafortuneLobe a0 = phong_like(0.10, 12), a1 = phong_like(0.25, 300), b0 = phong_like(0.08, 8), b1 = phong_like(0.20, 150);
  auto mix = [&](const LafortuneLobe& p, const LafortuneLobe& q) {
    return LafortuneLobe{(1 - w) * p.cx + w * q.cx, (1 - w) * p.cy + w * q.cy, (1 - w) * p.cz + w * q.cz,
                      std::exp((1 - w) * std::log(p.n) + w * std::log(q.n))};
  };
  Params p;
  for (int c = 0; c < 3; ++c) p.rho_d[c] = (1 - w) * rho_a[c] + w * rho_b[c];
  p.lobe_count = 2;
  p.lobes[0] = mix(a0, b0);
  p.lobes[1] = mix(a1, b1);
  return p;
}

SyntheticSurface synthetic_surface(int nx, int ny, int lobes, double noise_sigma, uint64_t seed) {
  SyntheticSurface s;
  for (int y = 0; y < ny; ++y)
    for (int x = 0; x < nx; ++x) {
      double u = (x + 0.5) / nx, v = (y + 0.5) / ny;
      double w = 0.5 + 0.5 * std::sin(2 * kPi * u) * std::sin(2 * kPi * v);
      Params truth = ceramic_truth(w);
      if (lobes == 1) {  // the sharp lobe alone (plastic-like single lobe)
        truth.lobe_count = 1;
        truth.lobes[0] = truth.lobes[1];
      }
      // Normals sweep azimuth 0..360 deg and elevation 10..70 deg across the grid.
      double az = 2 * kPi * u, el = (10 + 60 * v) * kPi / 180;
      V n = {std::sin(az) * std::cos(el), std::sin(el), std::cos(az) * std::cos(el)};
      V t = normalize(cross({0, 1, 0}, n));
      if (!(dot(t, t) > 0.5)) t = {1, 0, 0};
      V p = {0.03 * n[0], 0.05 + 0.03 * n[1], 0.03 * n[2]};
      uint64_t id = uint64_t(y) * nx + x;
      s.texels.push_back(synthesize(truth, rig_like_directions(p, n, t), noise_sigma, seed, id));
      s.truth.push_back(truth);
    }
  return s;
}

}  // namespace cider::fit
