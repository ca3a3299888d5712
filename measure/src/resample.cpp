#include "cider/resample.h"

#include <Eigen/Dense>
#include <tbb/parallel_for.h>
#include <unistd.h>

#include <glm/gtc/quaternion.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <unordered_map>

#include "cider/calibrate.h"
#include "cider/camera.h"
#include "cider/capture.h"
#include "cider/creases.h"
#include "cider/error.h"
#include "cider/files.h"
#include "cider/image_io.h"
#include "cider/progress.h"
#include "cider/rng.h"

namespace cider {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

Texel texel_at(const Scene& s, int geom, int prim, double bu, double bv, uint64_t id) {
  // A zero ray direction keeps the front-face (counter-clockwise) normals unflipped.
  SurfacePoint sp = s.surface_point(unsigned(geom), unsigned(prim), float(bu), float(bv), Vec3(0.0));
  Texel t;
  t.id = id;
  t.surface_id = geom;
  t.prim_id = prim;
  t.bary_u = float(bu);
  t.bary_v = float(bv);
  t.uv = sp.uv;
  t.position = sp.p;
  t.ng = sp.ng;
  // The samples file's frame is right-handed (bitangent = normal x tangent, docs/samples-
  // format.md) whatever the mesh's tangent handedness; the Lafortune family is unchanged by
  // the bitangent's sign, but a fitted normal offset along it is not.
  // The resampler sees the coarse mesh only (mesh_frame), as a scanner would; the normal
  // map's detail is kept as the truth for scoring.
  t.frame = Frame::from_normal_tangent(sp.mesh_frame.n, sp.mesh_frame.t);
  t.mesh_normal = sp.mesh_frame.n;
  t.true_normal = sp.shading.n;
  return t;
}

// Surface patches of about h x h for a mesh without UVs. A triangle larger than h^2 is cut
// into n x n sub-triangles (n = ceil(sqrt(A) / h)), a texel at each centroid. Smaller
// triangles share texels: in triangle order, a small triangle's centroid becomes a texel
// unless a texel facing the same way (normals within 60 deg: the two sides of a thin shell
// stay apart) lies within kPatchThinning h of it. The thinning is maximal, so every small
// triangle's centroid is within that distance of a texel, and the texels of a finely meshed
// surface come out about h apart (one per h^2 of surface; tests/test_resample.cpp).
constexpr double kPatchThinning = 0.87;

// The barycentrics (Embree's u, v) of the centroids of an n x n cut of a triangle.
template <class F>
void for_each_cut_centroid(int n, F&& f) {
  for (int i = 0; i < n; ++i)
    for (int j = 0; i + j < n; ++j) {
      f((i + 1.0 / 3) / n, (j + 1.0 / 3) / n);
      if (i + j < n - 1) f((i + 2.0 / 3) / n, (j + 2.0 / 3) / n);
    }
}

void append_patch_texels(const Scene& scene, int geom, double h, std::vector<Texel>& out) {
  const Mesh& m = scene.meshes()[size_t(geom)];
  const size_t nt = m.triangle_count();
  std::vector<int> cuts(nt);
  std::vector<glm::dvec3> centroid(nt), normal(nt);
  auto corner = [&](size_t t, int k) { return glm::dvec3(m.positions[m.indices[3 * t + size_t(k)]]); };
  for (size_t t = 0; t < nt; ++t) {
    const glm::dvec3 a = corner(t, 0), b = corner(t, 1), c = corner(t, 2);
    const glm::dvec3 cr = glm::cross(b - a, c - a);
    const double area = 0.5 * glm::length(cr);
    cuts[t] = std::max(1, int(std::ceil(std::sqrt(area) / h)));
    centroid[t] = (a + b + c) / 3.0;
    normal[t] = area > 0 ? cr / (2 * area) : glm::dvec3(0.0);
  }
  // Texel sites by grid cell of size r, so a site within r of a point is in its 27 cells.
  const double r = kPatchThinning * h;
  struct Site {
    glm::dvec3 p, n;
  };
  std::unordered_map<uint64_t, std::vector<Site>> sites;
  auto key = [&](const glm::dvec3& p, long dx, long dy, long dz) {
    return hash_ids({uint64_t(long(std::floor(p.x / r)) + dx), uint64_t(long(std::floor(p.y / r)) + dy),
                     uint64_t(long(std::floor(p.z / r)) + dz)});
  };
  auto covered = [&](const glm::dvec3& p, const glm::dvec3& n) {
    for (long dz = -1; dz <= 1; ++dz)
      for (long dy = -1; dy <= 1; ++dy)
        for (long dx = -1; dx <= 1; ++dx) {
          auto it = sites.find(key(p, dx, dy, dz));
          if (it == sites.end()) continue;
          for (const Site& s : it->second)
            if (glm::dot(s.n, n) > 0.5 && glm::length(s.p - p) < r) return true;
        }
    return false;
  };
  // The large triangles' texels are placed first, then the small triangles are thinned
  // against them and each other.
  std::vector<char> keep(nt, 0);
  for (size_t t = 0; t < nt; ++t) {
    if (cuts[t] == 1) continue;
    keep[t] = 1;
    const glm::dvec3 a = corner(t, 0), b = corner(t, 1), c = corner(t, 2);
    for_each_cut_centroid(cuts[t], [&](double u, double v) {
      const glm::dvec3 p = a + u * (b - a) + v * (c - a);
      sites[key(p, 0, 0, 0)].push_back({p, normal[t]});
    });
  }
  for (size_t t = 0; t < nt; ++t)
    if (cuts[t] == 1 && !covered(centroid[t], normal[t])) {
      keep[t] = 1;
      sites[key(centroid[t], 0, 0, 0)].push_back({centroid[t], normal[t]});
    }
  for (size_t t = 0; t < nt; ++t)
    if (keep[t])
      for_each_cut_centroid(cuts[t], [&](double u, double v) { out.push_back(texel_at(scene, geom, int(t), u, v, out.size())); });
}

// Bilinear interpolation at continuous OpenCV pixel coordinates (centres at integers).
bool bilinear(const ExrImage& img, double u, double v, double saturation, double out[3], const std::string& path) {
  int x0 = int(std::floor(u)), y0 = int(std::floor(v));
  double fx = u - x0, fy = v - y0;
  const int nc = int(img.channels.size());
  const int ch[3] = {img.channel("R"), img.channel("G"), img.channel("B")};
  const int sat = img.channel("saturated");
  for (int c = 0; c < 3; ++c) out[c] = 0;
  for (int dy = 0; dy < 2; ++dy)
    for (int dx = 0; dx < 2; ++dx) {
      double w = (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy);
      const float* px = &img.pixels[(size_t(y0 + dy) * img.width + (x0 + dx)) * nc];
      if (sat >= 0 && px[sat] > 0) return false;  // saturated in every exposure (hdr/ images)
      for (int c = 0; c < 3; ++c) {
        float val = px[ch[c]];
        if (!std::isfinite(val))
          throw Error(path, "NaN or Inf at pixel (" + std::to_string(x0 + dx) + ", " + std::to_string(y0 + dy) + ")");
        if (saturation > 0 && val >= saturation) return false;
        out[c] += w * val;
      }
    }
  return true;
}

// The standard uncertainty of a sample's bilinear value at (u, v), in pixel units: the RMS
// residual (10 degrees of freedom) of the least-squares quadratic in x, y through the 4 x 4
// pixels around it (the mean of R, G, B). What a quadratic cannot follow within two pixels
// (render noise, sub-pixel highlights, texture) is what the interpolation gets wrong; measured
// against exact samples in docs/fitting.md ("Sample weights").
double block_sigma(const ExrImage& img, double u, double v) {
  // P = I - A (A^T A)^-1 A^T for the fixed 4 x 4 grid, A's columns 1, x, y, x^2, xy, y^2.
  static const Eigen::Matrix<double, 16, 16> P = [] {
    Eigen::Matrix<double, 16, 6> A;
    for (int k = 0; k < 16; ++k) {
      const double x = k % 4 - 1.5, y = k / 4 - 1.5;
      A.row(k) << 1, x, y, x * x, x * y, y * y;
    }
    const Eigen::Matrix<double, 6, 6> AtA = A.transpose() * A;
    return Eigen::Matrix<double, 16, 16>(Eigen::Matrix<double, 16, 16>::Identity() - A * AtA.inverse() * A.transpose());
  }();
  const int x0 = int(std::floor(u)), y0 = int(std::floor(v));
  const int nc = int(img.channels.size());
  const int ch[3] = {img.channel("R"), img.channel("G"), img.channel("B")};
  Eigen::Matrix<double, 16, 1> b;
  for (int k = 0; k < 16; ++k) {
    const float* px = &img.pixels[(size_t(y0 - 1 + k / 4) * img.width + size_t(x0 - 1 + k % 4)) * nc];
    b(k) = (double(px[ch[0]]) + px[ch[1]] + px[ch[2]]) / 3;
  }
  return std::sqrt((P * b).squaredNorm() / 10);
}

}  // namespace

json ResampleOptions::to_json() const {
  return {{"atlas_resolution", texels.atlas_resolution}, {"patch_texel_size_m", texels.patch_texel_size},
          {"cameras", cameras}, {"min_cos", min_cos}, {"saturation", saturation},
          {"shadow_boundaries", shadow_boundaries}, {"normal_noise_deg", normal_noise_deg},
          {"camera_error_deg", camera_error_deg}, {"camera_error_mm", camera_error_mm}, {"seed", seed},
          {"include_held_out", include_held_out}, {"true_radiance", true_radiance}, {"max_samples", max_samples}};
}

ResampleOptions ResampleOptions::from_json(const json& j, const std::string& source) {
  ResampleOptions o;
  const char* field = "";
  try {
    auto get = [&](const char* key) -> const json& {
      field = key;
      return j.at(key);
    };
    o.texels.atlas_resolution = get("atlas_resolution").get<int>();
    o.texels.patch_texel_size = get("patch_texel_size_m").get<double>();
    o.cameras = get("cameras").get<std::string>();
    o.min_cos = get("min_cos").get<double>();
    o.saturation = get("saturation").get<double>();
    o.shadow_boundaries = get("shadow_boundaries").get<bool>();
    o.normal_noise_deg = get("normal_noise_deg").get<double>();
    o.camera_error_deg = get("camera_error_deg").get<double>();
    o.camera_error_mm = get("camera_error_mm").get<double>();
    o.seed = get("seed").get<uint64_t>();
    o.include_held_out = get("include_held_out").get<bool>();
    o.true_radiance = get("true_radiance").get<bool>();
    o.max_samples = get("max_samples").get<int>();
  } catch (const json::exception& e) {
    throw Error(source, std::string("resample_options.") + field + ": " + e.what());
  }
  o.validate(source);
  return o;
}

void ResampleOptions::validate(const std::string& source) const {
  auto check = [&](bool ok, const char* field, const char* option, double v, const char* rule) {
    if (!ok) throw Error(source, std::string(field) + " (" + option + ") = " + fmt(v) + ": " + rule);
  };
  check(texels.atlas_resolution >= 0 && texels.atlas_resolution <= 65536, "atlas_resolution", "--atlas",
        texels.atlas_resolution, "must be in [1, 65536] texels per UV unit, or 0 (auto: two pixel footprints a texel)");
  check(texels.patch_texel_size >= 0 && texels.patch_texel_size < 1, "patch_texel_size_m", "--patch-texel",
        texels.patch_texel_size, "must be in (0, 1) m, or 0 for two pixel footprints at the object");
  check(min_cos >= 0 && min_cos < 1, "min_cos", "--min-cos", min_cos, "must be in [0, 1) (a cosine; 1 keeps no sample)");
  check(saturation >= 0 && std::isfinite(saturation), "saturation", "--saturation", saturation, "must be a finite number >= 0");
  check(normal_noise_deg >= 0 && normal_noise_deg <= 90, "normal_noise_deg", "--normal-noise", normal_noise_deg,
        "must be in [0, 90] degrees");
  check(camera_error_deg >= 0 && camera_error_deg <= 90, "camera_error_deg", "--camera-error-deg", camera_error_deg,
        "must be in [0, 90] degrees");
  check(camera_error_mm >= 0 && camera_error_mm <= 1e4, "camera_error_mm", "--camera-error-mm", camera_error_mm,
        "must be in [0, 1e4] mm");
  check(max_samples >= 0, "max_samples", "--max-samples", max_samples, "must be >= 0 (0 = all)");
  if (cameras != "true" && cameras != "estimated")
    throw Error(source, "cameras (--cameras) = \"" + cameras + "\": must be \"true\" or \"estimated\"");
}

PinholeCamera perturb_camera(const PinholeCamera& cam, int rig_camera, double deg, double mm, uint64_t seed) {
  Rng rng(hash_ids({seed, uint64_t(rig_camera), 0x63616d657272ull}));
  auto direction = [&] {
    Vec3 d(rng.normal(), rng.normal(), rng.normal());
    return glm::normalize(d);
  };
  const Vec3 axis = direction(), shift = direction();
  // R' = dR R, with dR the rotation by `deg` about `axis` (camera frame); C' = C + R^T (mm shift).
  const glm::dmat3 dR = glm::mat3_cast(glm::angleAxis(deg * std::numbers::pi / 180, axis));
  PinholeCamera out = cam;
  out.R = dR * cam.R;
  const Vec3 centre = cam.center() + glm::transpose(cam.R) * (shift * (mm * 1e-3));
  out.t = -out.R * centre;
  return out;
}

std::vector<Texel> make_texels(const Scene& scene, const TexelOptions& o) {
  std::vector<Texel> out;
  for (size_t g = 0; g < scene.meshes().size(); ++g) {
    const Mesh& m = scene.meshes()[g];
    if (!m.uvs.empty()) {
      // UV atlas: texel (i, j) centred at ((i + 0.5)/R, (j + 0.5)/R), on the first triangle
      // that contains it in UV space.
      const int R = o.atlas_resolution;
      std::vector<int> owner(size_t(R) * R, -1);
      std::vector<float> bu(size_t(R) * R), bv(size_t(R) * R);
      for (size_t t = 0; t < m.triangle_count(); ++t) {
        glm::dvec2 a(m.uvs[m.indices[3 * t]]), b(m.uvs[m.indices[3 * t + 1]]), c(m.uvs[m.indices[3 * t + 2]]);
        double det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
        if (std::abs(det) < 1e-18) continue;
        int i0 = std::max(0, int(std::floor(std::min({a.x, b.x, c.x}) * R - 0.5)));
        int i1 = std::min(R - 1, int(std::ceil(std::max({a.x, b.x, c.x}) * R - 0.5)));
        int j0 = std::max(0, int(std::floor(std::min({a.y, b.y, c.y}) * R - 0.5)));
        int j1 = std::min(R - 1, int(std::ceil(std::max({a.y, b.y, c.y}) * R - 0.5)));
        for (int j = j0; j <= j1; ++j)
          for (int i = i0; i <= i1; ++i) {
            size_t k = size_t(j) * R + i;
            if (owner[k] >= 0) continue;
            glm::dvec2 p((i + 0.5) / R, (j + 0.5) / R);
            double l1 = ((p.x - a.x) * (c.y - a.y) - (c.x - a.x) * (p.y - a.y)) / det;
            double l2 = ((b.x - a.x) * (p.y - a.y) - (p.x - a.x) * (b.y - a.y)) / det;
            if (l1 < -1e-9 || l2 < -1e-9 || l1 + l2 > 1 + 1e-9) continue;
            owner[k] = int(t);
            bu[k] = float(l1);
            bv[k] = float(l2);
          }
      }
      for (size_t k = 0; k < owner.size(); ++k)
        if (owner[k] >= 0) out.push_back(texel_at(scene, int(g), owner[k], bu[k], bv[k], out.size()));
    } else {
      append_patch_texels(scene, int(g), o.patch_texel_size, out);
    }
  }
  return out;
}

namespace {

// Each used normal is the true one tilted by an angle ~ |N(0, sigma)| in a uniform direction
// (a scanner's normal error); the tangent frame is rebuilt around it.
void perturb_normals(std::vector<Texel>& texels, const ResampleOptions& o) {
  for (Texel& t : texels) {
    Rng rng(hash_ids({o.seed, t.id, 0x6e6f726dull}));
    const double g = rng.normal(), phi = 2 * std::numbers::pi * rng.uniform();
    const double ang = std::abs(g) * o.normal_noise_deg * std::numbers::pi / 180;
    Vec3 n = t.frame.to_world({std::sin(ang) * std::cos(phi), std::sin(ang) * std::sin(phi), std::cos(ang)});
    t.frame = Frame::from_normal_tangent(glm::normalize(n), t.frame.t);
  }
}

// The pixel value at which a sample counts as saturated: the option, else the rig sensor's
// full well (when noise is on), else none (0).
double saturation_level(const json& manifest, const ResampleOptions& o) {
  double saturation = o.saturation;
  if (saturation <= 0 && manifest.at("rig").contains("sensor")) {
    const json& s = manifest["rig"]["sensor"];
    if (s.value("enabled", false) && s.value("full_well_e", 0.0) > 0)
      saturation = s["full_well_e"].get<double>() / s["gain_e_per_unit"].get<double>() * (1 - 1e-6);
  }
  return saturation;
}

// A texel a camera sees properly, where, and its pixel footprint's corners on the surface.
struct Seen {
  uint32_t texel;
  double u, v;
  Vec3 wo;  // local
  std::array<Vec3, 4> corner, corner_ng;
};

// Texels this camera sees properly: in front, not grazing, inside the image with the 4 x 4
// block around the 2 x 2 bilinear one (block_sigma), unoccluded, and not at a silhouette (the
// footprint's corners all land on the same surface, on the texel's tangent plane).
std::vector<Seen> seen_texels(const Scene& sc, const PinholeCamera& cam, const std::vector<Texel>& texels,
                              const ResampleOptions& o) {
  const double eps = sc.ray_epsilon();
  const Vec3 eye = cam.center();
  std::vector<char> ok(texels.size(), 0);
  std::vector<Seen> seen_all(texels.size());
  tbb::parallel_for(size_t(0), texels.size(), [&](size_t i) {
    const Texel& t = texels[i];
    Vec3 d = eye - t.position;
    double dist = glm::length(d);
    Vec3 wo = d / dist;
    if (glm::dot(wo, t.ng) <= 0 || glm::dot(wo, t.frame.n) < o.min_cos) return;
    auto px = cam.project(t.position);
    if (!px) return;
    double u = px->x, vv = px->y;
    int x0 = int(std::floor(u)), y0 = int(std::floor(vv));
    if (x0 < 1 || y0 < 1 || x0 + 2 >= cam.K.width || y0 + 2 >= cam.K.height) return;
    if (sc.occluded(t.position + t.ng * eps, wo, dist - 2 * eps)) return;
    Seen s{uint32_t(i), u, vv, t.frame.to_local(wo), {}, {}};
    const double tol = 3.0 * dist / cam.K.fx;  // three pixel footprints
    const double cx[4] = {x0 - 0.5, x0 + 1.5, x0 - 0.5, x0 + 1.5}, cy[4] = {y0 - 0.5, y0 - 0.5, y0 + 1.5, y0 + 1.5};
    for (int c = 0; c < 4; ++c) {
      const auto sp = sc.intersect(eye, cam.ray_direction(cx[c], cy[c]));
      if (!sp || sp->surface_id != t.surface_id || std::abs(glm::dot(sp->p - t.position, t.ng)) > tol) return;
      s.corner[c] = sp->p;
      s.corner_ng[c] = sp->ng;
    }
    seen_all[i] = s;
    ok[i] = 1;
  });
  std::vector<Seen> seen;
  for (size_t i = 0; i < texels.size(); ++i)
    if (ok[i]) seen.push_back(seen_all[i]);
  return seen;
}

struct Dropped {
  size_t grazing = 0, shadow = 0, boundary = 0, saturated = 0;
};

// One sample per seen texel that the capture's lamp lights (and whose footprint corners it
// lights, when shadow boundaries are dropped), into `samples`; returns how many.
size_t sample_capture(const Scene& sc, const json& cap, const ExrImage& img, const std::string& image_path,
                      double saturation, const std::vector<Seen>& seen, const std::vector<Texel>& texels,
                      const ResampleOptions& o, std::vector<std::vector<fit::SampleRecord>>& samples, Dropped& dropped) {
  const double eps = sc.ray_epsilon();
  Vec3 L{cap.at("lamp_position_world_m")[0].get<double>(), cap["lamp_position_world_m"][1].get<double>(),
         cap["lamp_position_world_m"][2].get<double>()};
  const double I = cap.at("lamp_intensity_W_per_sr").get<double>();
  const uint32_t cap_index = cap.at("index").get<uint32_t>();
  std::vector<char> took(seen.size(), 0);
  std::vector<uint8_t> why(seen.size(), 0);
  tbb::parallel_for(size_t(0), seen.size(), [&](size_t k) {
    const Seen& s = seen[k];
    const Texel& t = texels[s.texel];
    Vec3 d = L - t.position;
    double d2 = glm::dot(d, d), dist = std::sqrt(d2);
    Vec3 wi = d / dist;
    double cos_i = glm::dot(wi, t.frame.n);
    if (glm::dot(wi, t.ng) <= 0 || cos_i < o.min_cos) return void(why[k] = 1);
    if (sc.occluded(t.position + t.ng * eps, wi, dist - 2 * eps)) return void(why[k] = 2);
    if (o.shadow_boundaries)
      for (int c = 0; c < 4; ++c) {
        Vec3 dc = L - s.corner[c];
        double lc = glm::length(dc);
        Vec3 side = s.corner_ng[c] * (glm::dot(s.corner_ng[c], dc) >= 0 ? eps : -eps);
        if (sc.occluded(s.corner[c] + side, dc / lc, lc - 2 * eps)) return void(why[k] = 3);
      }
    double rgb[3];
    if (!bilinear(img, s.u, s.v, saturation, rgb, image_path)) return void(why[k] = 4);
    // Radiance over the lamp's irradiance at the point, I cos(theta_i) / d^2.
    double scale = d2 / (I * cos_i);
    Vec3 wl = t.frame.to_local(wi);
    fit::SampleRecord r{{float(wl.x), float(wl.y), float(wl.z)},
                        {float(s.wo.x), float(s.wo.y), float(s.wo.z)},
                        {float(rgb[0] * scale), float(rgb[1] * scale), float(rgb[2] * scale)},
                        cap_index,
                        float(block_sigma(img, s.u, s.v) * scale)};
    samples[s.texel].push_back(r);
    took[k] = 1;
  });
  size_t taken = 0;
  for (size_t k = 0; k < seen.size(); ++k) {
    taken += took[k];
    dropped.grazing += why[k] == 1;
    dropped.shadow += why[k] == 2;
    dropped.boundary += why[k] == 3;
    dropped.saturated += why[k] == 4;
  }
  return taken;
}

// With max_samples, each texel keeps a deterministic subset.
void keep_max_samples(std::vector<std::vector<fit::SampleRecord>>& samples, const std::vector<Texel>& texels,
                      const ResampleOptions& o) {
  if (o.max_samples > 0)
    for (size_t i = 0; i < texels.size(); ++i) {
      auto& s = samples[i];
      if (int(s.size()) <= o.max_samples) continue;
      // Keep the max_samples with the smallest hash of (seed, texel, capture): a subset that
      // does not depend on the order samples were found in, and nests as max_samples grows.
      std::vector<std::pair<uint64_t, fit::SampleRecord>> keyed;
      keyed.reserve(s.size());
      for (const fit::SampleRecord& r : s) keyed.push_back({hash_ids({o.seed, 0x5A4Du, texels[i].id, uint64_t(r.capture)}), r});
      std::nth_element(keyed.begin(), keyed.begin() + o.max_samples, keyed.end(),
                       [](const auto& a, const auto& b) { return a.first < b.first; });
      keyed.resize(size_t(o.max_samples));
      std::sort(keyed.begin(), keyed.end(), [](const auto& a, const auto& b) { return a.second.capture < b.second.capture; });
      s.clear();
      for (const auto& k : keyed) s.push_back(k.second);
    }
}

}  // namespace

namespace {
// The camera a view's samples are projected with: the manifest's (true) or the calibration's
// estimate, turned and moved by the requested camera error.
PinholeCamera resampling_camera(const json& view, const std::map<int, PinholeCamera>& estimated, const ResampleOptions& o,
                                const std::string& capture_dir, const std::string& mpath) {
  const int v = view.at("view").get<int>();
  PinholeCamera cam = camera_from_view(view, mpath);
  if (o.cameras == "estimated") {
    auto it = estimated.find(v);
    if (it == estimated.end())
      throw Error((fs::path(capture_dir) / "calibration" / "cameras_estimated.json").string(),
                  "has no estimate for view " + std::to_string(v) + " (its camera failed to calibrate)");
    cam = it->second;
  }
  if (o.camera_error_deg != 0 || o.camera_error_mm != 0)
    cam = perturb_camera(cam, view.at("camera").get<int>(), o.camera_error_deg, o.camera_error_mm, o.seed);
  return cam;
}

// The samples file of the texels and their samples, its header and the summary's counts,
// histogram, warnings and stats (with what was dropped and each view's counts).
fit::SamplesFile samples_file(const std::vector<Texel>& texels, const std::vector<std::vector<fit::SampleRecord>>& samples,
                              const Dropped& dropped, const json& per_view, ResampleSummary& sum,
                              const std::string& capture_dir, const json& manifest, const ResampleOptions& o,
                              double saturation, bool ldr) {
  fit::SamplesFile f;
  sum.histogram.assign(41, 0);
  json true_normals = json::array(), mesh_normals = json::array();
  size_t unseen = 0;  // texels without a sample
  bool truth_differs = false, mesh_differs = false;
  for (size_t i = 0; i < texels.size(); ++i) {
    const Texel& t = texels[i];
    fit::TexelRecord r;
    r.id = t.id;
    r.surface_id = t.surface_id;
    r.uv[0] = float(t.uv.x);
    r.uv[1] = float(t.uv.y);
    for (int c = 0; c < 3; ++c) {
      r.position[c] = float(t.position[c]);
      r.normal[c] = float(t.frame.n[c]);
      r.tangent[c] = float(t.frame.t[c]);
    }
    f.add(r, samples[i]);
    sum.samples += samples[i].size();
    sum.histogram[std::min<size_t>(40, samples[i].size() / 25)]++;
    if (samples[i].size() < 20) ++sum.texels_below_min;
    if (samples[i].empty()) ++unseen;
    true_normals.push_back({t.true_normal.x, t.true_normal.y, t.true_normal.z});
    mesh_normals.push_back({t.mesh_normal.x, t.mesh_normal.y, t.mesh_normal.z});
    // Written only when they differ from the frame normals (float records): normal noise,
    // or a normal map.
    const Vec3 written(r.normal[0], r.normal[1], r.normal[2]);
    truth_differs = truth_differs || glm::length(t.true_normal - written) > 1e-6;
    mesh_differs = mesh_differs || glm::length(t.mesh_normal - written) > 1e-6;
  }
  sum.texels = texels.size();
  if (sum.samples == 0)
    throw Error(capture_dir, "no texel got a single sample (" + std::to_string(texels.size()) +
                                 " texels): check the cameras, --min-cos and --saturation");
  if (2 * unseen > texels.size())
    sum.warnings.push_back(std::to_string(unseen) + " of " + std::to_string(texels.size()) +
                           " texels (more than half) got no sample: parts of the object no camera saw, or that run "
                           "past the frame, cannot be fitted");
  sum.stats = {{"texels", sum.texels},
               {"samples", sum.samples},
               {"texels_with_fewer_than_20_samples", sum.texels_below_min},
               {"histogram_bin_width", 25},
               {"histogram", sum.histogram},
               {"dropped", {{"grazing_or_below_horizon", dropped.grazing}, {"shadowed", dropped.shadow},
                            {"shadow_boundary", dropped.boundary}, {"saturated", dropped.saturated}}},
               {"per_view", per_view}};
  f.header = {{"source", "cider resample"},
              {"capture", capture_dir},
              {"capture_config_hash", manifest.value("config_hash", "")},
              {"cameras", o.cameras},
              {"frame", "texel tangent frame (x tangent, y bitangent, z normal) of the mesh normal the resampler used"},
              {"reflectance", "bilinear pixel value (radiance) / (I cos(theta_i) / d^2), 1/sr"},
              {"sigma", "RMS residual of a quadratic through the 4 x 4 pixels around the sample, same scale, 1/sr"},
              {"min_cos", o.min_cos},
              {"saturation", saturation},
              {"shadow_boundaries_dropped", o.shadow_boundaries},
              {"held_out_included", o.include_held_out},
              {"images", ldr ? "hdr/: LDR brackets merged and white-balanced by the calibration stage"
                             : "images/: the rendered linear radiance"},
              {"texels", {{"atlas_resolution", o.texels.atlas_resolution}, {"patch_texel_size_m", o.texels.patch_texel_size}}},
              {"normal_noise_deg", o.normal_noise_deg},
              {"camera_error", {{"deg", o.camera_error_deg}, {"mm", o.camera_error_mm}, {"seed", o.seed}}},
              {"resample_options", o.to_json()},
              {"stats", sum.stats},
              {"warnings", sum.warnings}};
  if (truth_differs) f.header["true_normals"] = true_normals;
  if (mesh_differs) f.header["mesh_normals"] = mesh_normals;
  return f;
}
}  // namespace

namespace {
// Two pixel footprints at the object: its bounds' centre, seen from the nearest camera of the
// capture (distance / fx), so that a texel covers about 2 x 2 pixels there.
double footprint_patch_size(const Scene& scene, const json& manifest, const std::string& mpath) {
  const Vec3 centre = 0.5 * (scene.bounds_min() + scene.bounds_max());
  double m_per_pixel = std::numeric_limits<double>::infinity();
  for (const json& v : manifest.at("views")) {
    const PinholeCamera cam = camera_from_view(v, mpath);
    m_per_pixel = std::min(m_per_pixel, glm::length(cam.center() - centre) / cam.K.fx);
  }
  if (!std::isfinite(m_per_pixel)) throw Error(mpath, "no views: no pixel footprint to size the texels by");
  return std::min(0.5, 2 * m_per_pixel);
}

}  // namespace

int auto_atlas_resolution(const Scene& scene, double texel_m) {
  double world = 0, uv = 0;
  for (const Mesh& m : scene.meshes()) {
    if (m.uvs.empty()) continue;
    for (size_t t = 0; t < m.triangle_count(); ++t) {
      const uint32_t a = m.indices[3 * t], b = m.indices[3 * t + 1], c = m.indices[3 * t + 2];
      world += 0.5 * glm::length(glm::cross(glm::dvec3(m.positions[b] - m.positions[a]), glm::dvec3(m.positions[c] - m.positions[a])));
      const glm::dvec2 e1 = m.uvs[b] - m.uvs[a], e2 = m.uvs[c] - m.uvs[a];
      uv += 0.5 * std::abs(e1.x * e2.y - e1.y * e2.x);
    }
  }
  if (!(uv > 0) || !(texel_m > 0)) return 1;  // no UV-mapped surface: the atlas is not used
  return int(std::clamp(std::ceil(std::sqrt(world / uv) / texel_m), 1.0, 65536.0));
}

namespace {
// How the surfaces are cut into texels, for the log and the samples header.
std::string texel_layout(const Scene& scene, const TexelOptions& t) {
  bool atlas = false, patches = false;
  for (const Mesh& m : scene.meshes()) (m.uvs.empty() ? patches : atlas) = true;
  std::string s;
  if (atlas) s = "UV atlas " + std::to_string(t.atlas_resolution) + " x " + std::to_string(t.atlas_resolution);
  if (patches) {
    char b[160];
    std::snprintf(b, sizeof b, "%ssurface patches of %.3g mm (surfaces without UVs: the atlas does not apply)",
                  atlas ? "; " : "", t.patch_texel_size * 1e3);
    s += b;
  }
  return s;
}
}  // namespace

ExrImage read_measured_image(const CaptureFiles& files, const json& cap, bool ldr, const PinholeCamera& cam,
                             std::string& image_path) {
  const std::string image_name = cap.at("image").get<std::string>();
  const std::string relative = ldr ? hdr_image_name(image_name) : image_name;
  image_path = files.path(relative);
  ExrImage img = files.exr(relative);
  if (img.width != cam.K.width || img.height != cam.K.height)
    throw Error(image_path, "is " + std::to_string(img.width) + "x" + std::to_string(img.height) +
                                " but the manifest's camera is " + std::to_string(cam.K.width) + "x" + std::to_string(cam.K.height));
  if (img.channel("R") < 0 || img.channel("G") < 0 || img.channel("B") < 0) throw Error(image_path, "has no R, G, B channels");
  return img;
}

std::map<int, PinholeCamera> resampling_cameras(const std::string& capture_dir, const ResampleOptions& o) {
  const json manifest = load_manifest(capture_dir);
  const std::string mpath = (fs::path(capture_dir) / "manifest.json").string();
  std::map<int, PinholeCamera> estimated, out;
  if (o.cameras == "estimated") estimated = load_estimated_views(capture_dir);
  for (const json& view : manifest.at("views"))
    out[view.at("view").get<int>()] = resampling_camera(view, estimated, o, capture_dir, mpath);
  return out;
}

ResampleSummary resample_capture(const std::string& capture_dir, const std::string& samples_path, const ResampleOptions& o) {
  auto t0 = std::chrono::steady_clock::now();
  o.validate("resample options");
  const json manifest = load_manifest(capture_dir);
  const std::string mpath = (fs::path(capture_dir) / "manifest.json").string();
  if (manifest.value("status", "") != "complete")
    throw Error(mpath, "the capture is incomplete (status \"" + manifest.value("status", "?") + "\"): finish it with cider render --resume");
  if (!(o.camera_error_deg >= 0 && o.camera_error_deg <= 90))
    throw Error("--camera-error-deg", "expected an angle in [0, 90] degrees, got " + std::to_string(o.camera_error_deg));
  if (!(o.camera_error_mm >= 0 && o.camera_error_mm <= 1000))
    throw Error("--camera-error-mm", "expected a distance in [0, 1000] mm, got " + std::to_string(o.camera_error_mm));
  if (o.cameras != "true" && o.cameras != "estimated")
    throw Error("--cameras", "expected true or estimated, got \"" + o.cameras + "\"");
  std::map<int, PinholeCamera> estimated;
  if (o.cameras == "estimated") estimated = load_estimated_views(capture_dir);
  auto scene = Scene::load_gltf((fs::path(capture_dir) / manifest.at("scene").at("file").get<std::string>()).string());
  // Two pixel footprints at the object: the patch texels' default size and the reach within
  // which creases are looked for.
  const double two_footprints = footprint_patch_size(*scene, manifest, mpath);
  TexelOptions texel_options = o.texels;
  if (texel_options.patch_texel_size == 0) texel_options.patch_texel_size = two_footprints;
  if (texel_options.atlas_resolution == 0) texel_options.atlas_resolution = auto_atlas_resolution(*scene, two_footprints);
  std::vector<Texel> texels = make_texels(*scene, texel_options);
  if (o.normal_noise_deg > 0) perturb_normals(texels, o);
  ResampleSummary sum;
  sum.texel_layout = texel_layout(*scene, texel_options);
  if (o.progress) std::fprintf(stderr, "resample: %zu texels: %s\n", texels.size(), sum.texel_layout.c_str());
  const bool ldr = manifest.contains("ldr") && !o.true_radiance;
  const double saturation = saturation_level(manifest, o);

  std::vector<std::vector<fit::SampleRecord>> samples(texels.size());
  const json& views = manifest.at("views");
  const json& captures = manifest.at("captures");
  const CaptureFiles files(capture_dir, manifest);
  Progress line("resample", "view", views.size(), o.progress);
  json per_view = json::array();
  Dropped dropped;
  for (size_t vi = 0; vi < views.size(); ++vi) {
    const json& view = views[vi];
    const int v = view.at("view").get<int>();
    const PinholeCamera cam = resampling_camera(view, estimated, o, capture_dir, mpath);
    const std::vector<Seen> seen = seen_texels(*scene, cam, texels, o);
    // Each of the view's captures (not held out): one sample per seen texel that the lamp lights.
    size_t view_samples = 0;
    for (const json& cap : captures) {
      if (cap.at("view").get<int>() != v) continue;
      if (cap.value("held_out", false) && !o.include_held_out) continue;
      std::string image_path;
      const ExrImage img = read_measured_image(files, cap, ldr, cam, image_path);
      view_samples += sample_capture(*scene, cap, img, image_path, saturation, seen, texels, o, samples, dropped);
    }
    per_view.push_back({{"view", v}, {"texels_seen", seen.size()}, {"samples", view_samples}});
    line.update(double(vi + 1));
  }
  line.finish();

  if (o.max_samples > 0) keep_max_samples(samples, texels, o);
  fit::SamplesFile f = samples_file(texels, samples, dropped, per_view, sum, capture_dir, manifest, o, saturation, ldr);
  // Creases within two pixel footprints of each texel (the bilinear block and its
  // neighbours): written only where the mesh has one.
  const std::vector<double> jumps = normal_jumps(*scene, texels, two_footprints);
  f.header["normal_jump_radius_m"] = two_footprints;  // the creases were looked for
  if (std::any_of(jumps.begin(), jumps.end(), [](double j) { return j > 0; })) f.header["normal_jump_deg"] = jumps;
  // The sizes used (0 asks for the footprint's).
  f.header["texels"]["patch_texel_size_m"] = texel_options.patch_texel_size;
  f.header["texels"]["atlas_resolution"] = texel_options.atlas_resolution;
  f.header["texels"]["layout"] = sum.texel_layout;
  fit::write_samples(samples_path, f);
  sum.seconds = seconds_since(t0);
  return sum;
}

}  // namespace cider
