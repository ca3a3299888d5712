#include "cider/eval/refine.h"

#include <tbb/parallel_for.h>

#include <Eigen/Dense>
#include <glm/gtc/quaternion.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <numbers>
#include <unordered_map>

#include "cider/capture.h"
#include "cider/image_io.h"
#include "cider/integrator.h"
#include "cider/error.h"
#include "cider/eval/evaluate.h"
#include "cider/eval/texel_map.h"
#include "cider/rig.h"
#include "cider/files.h"
#include "cider/fit/model.h"
#include "cider/fit/shared_lobes.h"
#include "cider/format.h"
#include "cider/opt/lm.h"
#include "cider/resample.h"
#include "cider/rng.h"
#include "cider/scene.h"

namespace cider::eval {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// One quadrature point of a pixel's box: where its camera ray hits the mesh, the mesh frame
// and horizon there, the direction to the camera, and the texels that shade it.
struct Point {
  float p[3], t[3], b[3], n[3], h[3], wo[3];
  TexelWeights texels;  // n = 0: no hit, or no valid texel (black)
};

// One sample as the model reads it: its texel and capture, the 2 x 2 pixels and bilinear
// weights of the resampler's read, the factor from radiance to reflectance, the measured
// value, and its directions in the texel frame (the per-texel model's prediction).
struct ReadSample {
  uint32_t texel, capture;
  uint32_t pixel[4];
  uint32_t meas[4];  // the (capture, pixel) measurements of those pixels
  float weight[4];
  double scale;
  double weight_radiance;  // 1 / scale: the residual in radiance, as the pixel measured it
  double weight_fit;        // the refit's: weight_radiance, 0.01 of it where the sample is above the tone's peak
  bool check = false;  // of a check view: not refitted to, it tells whether a step generalises
  double measured[3];
  double wi[3], wo[3];
};

// A (capture, pixel) that samples read: measured from the capture's image, modelled once.
struct Measurement {
  uint32_t capture, pixel;
  bool check;
};

// The model under the current maps: every measured pixel (radiance, 3 each) and every
// sample's read of them (reflectance, 3 each).
struct Model {
  std::vector<double> pixels, reads;
};

struct Lamp {
  Vec3 position;
  double intensity = 0;
  bool held_out = false;
};

class Problem {
 public:
  Problem(const std::string& capture_dir, const std::string& samples_path, const fit::SurfaceFit& base, int quadrature,
          int check_every, bool progress)
      : sf_(fit::read_samples(samples_path)), q_(quadrature), check_every_(check_every) {
    if (!sf_.header.contains("resample_options"))
      throw Error(samples_path, "names no resample_options (not written by cider resample): the refinement needs the "
                                "cameras and pixels the samples were read from");
    const ResampleOptions ro = ResampleOptions::from_json(sf_.header["resample_options"], samples_path);
    const json manifest = load_manifest(capture_dir);
    const std::string mpath = (fs::path(capture_dir) / "manifest.json").string();
    if (sf_.header.value("capture_config_hash", "") != manifest.value("config_hash", ""))
      throw Error(samples_path, "was not read from the capture " + capture_dir + " (its capture_config_hash differs)");
    if (base.texels.size() != sf_.texels.size())
      throw Error(samples_path, "has " + std::to_string(sf_.texels.size()) + " texels but the fit " +
                                    std::to_string(base.texels.size()));
    const Rig rig = Rig::from_json(manifest.at("rig"), mpath);
    tone_ = tone_for(rig, 0.5);
    // Quadrature 0: each pixel is the mean over the capture's own camera rays, as the renderer
    // cast them (their sub-pixel positions follow from the render seed, the view and the pixel).
    per_ = q_ > 0 ? size_t(q_) * size_t(q_) : size_t(rig.render.spp);
    render_seed_ = rig.render.seed;
    scene_ = Scene::load_gltf((fs::path(capture_dir) / manifest.at("scene").at("file").get<std::string>()).string());
    const std::map<int, PinholeCamera> cameras = resampling_cameras(capture_dir, ro);
    std::map<uint32_t, int> capture_view;
    std::map<uint32_t, size_t> capture_position;  // index -> position in the manifest's captures
    for (const json& c : manifest.at("captures")) {
      const uint32_t index = c.at("index").get<uint32_t>();
      capture_position[index] = capture_position.size();
      Lamp l;
      const json& p = c.at("lamp_position_world_m");
      l.position = {p.at(0).get<double>(), p.at(1).get<double>(), p.at(2).get<double>()};
      l.intensity = c.at("lamp_intensity_W_per_sr").get<double>();
      l.held_out = c.value("held_out", false);
      if (lamps_.size() <= index) lamps_.resize(index + 1);
      lamps_[index] = l;
      capture_view[index] = c.at("view").get<int>();
    }
    valid_.resize(sf_.texels.size());
    for (size_t i = 0; i < valid_.size(); ++i) valid_[i] = fit::has_fit(base.texels[i].status);
    // The texel weights of every point depend on the texels' validity and the geometry only.
    const TexelMap map(sf_, fitted_shading(sf_, base), TexelFilter::Bilinear);

    // Each sample's read: its 2 x 2 pixels, found (and numbered) per view.
    std::map<int, std::unordered_map<uint64_t, uint32_t>> pixel_ids;
    struct PixelKey {
      int view, x, y;
    };
    std::vector<PixelKey> pixels;
    for (size_t i = 0; i < sf_.texels.size(); ++i) {
      if (!valid_[i]) continue;
      const fit::TexelRecord& r = sf_.texels[i];
      const Vec3 pos(r.position[0], r.position[1], r.position[2]);
      const Vec3 normal = glm::normalize(Vec3(r.normal[0], r.normal[1], r.normal[2]));
      for (uint32_t k = 0; k < r.count; ++k) {
        const fit::SampleRecord& s = sf_.samples[r.first + k];
        if (s.capture >= lamps_.size() || !capture_view.count(s.capture))
          throw Error(samples_path, "texel " + std::to_string(r.id) + ": a sample of capture " + std::to_string(s.capture) +
                                        ", which the capture's manifest does not have");
        const Lamp& lamp = lamps_[s.capture];
        if (lamp.held_out) continue;  // held-out captures stay out of the fit
        const int view = capture_view[s.capture];
        const auto cam = cameras.find(view);
        const auto px = cam->second.project(pos);
        if (!px) continue;
        ReadSample rs{};
        rs.texel = uint32_t(i);
        rs.capture = s.capture;
        rs.check = check_every_ > 0 && view % check_every_ == check_every_ - 1;
        const int x0 = int(std::floor(px->x)), y0 = int(std::floor(px->y));
        const double fx = px->x - x0, fy = px->y - y0;
        auto& ids = pixel_ids[view];
        for (int c = 0; c < 4; ++c) {
          const int x = x0 + (c & 1), y = y0 + (c >> 1);
          const uint64_t key = (uint64_t(uint32_t(y)) << 32) | uint32_t(x);
          auto [it, added] = ids.emplace(key, uint32_t(pixels.size()));
          if (added) pixels.push_back({view, x, y});
          rs.pixel[c] = it->second;
          rs.weight[c] = float(((c & 1) ? fx : 1 - fx) * ((c >> 1) ? fy : 1 - fy));
        }
        const Vec3 d = lamp.position - pos;
        const double d2 = glm::dot(d, d);
        const double cos_i = glm::dot(d / std::sqrt(d2), normal);
        if (!(cos_i > 0)) continue;
        rs.scale = d2 / (lamp.intensity * cos_i);
        rs.weight_radiance = 1.0 / rs.scale;
        {
          double level = 0;
          for (int c = 0; c < 3; ++c) level = std::max(level, double(s.rgb[c]) * rs.weight_radiance);
          rs.weight_fit = level < tone_.peak_radiance ? rs.weight_radiance : 0.01 * rs.weight_radiance;
        }
        for (int c = 0; c < 3; ++c) {
          rs.measured[c] = s.rgb[c];
          rs.wi[c] = s.wi[c];
          rs.wo[c] = s.wo[c];
        }
        samples_.push_back(rs);
      }
    }
    if (samples_.empty()) throw Error(samples_path, "no sample of a fitted texel: nothing to refine");
    // The (capture, pixel) pairs the samples read, each measured once from its image.
    std::unordered_map<uint64_t, uint32_t> meas_ids;
    for (ReadSample& rs : samples_)
      for (int c = 0; c < 4; ++c) {
        const uint64_t key = (uint64_t(rs.capture) << 32) | rs.pixel[c];
        auto [it, added] = meas_ids.emplace(key, uint32_t(meas_.size()));
        if (added) meas_.push_back({rs.capture, rs.pixel[c], rs.check});
        rs.meas[c] = it->second;
      }
    all_meas_.resize(meas_.size());
    for (uint32_t u = 0; u < meas_.size(); ++u) all_meas_[u] = u;
    std::map<uint32_t, std::vector<uint32_t>> by_capture;
    for (uint32_t u = 0; u < meas_.size(); ++u) by_capture[meas_[u].capture].push_back(u);
    std::vector<std::pair<uint32_t, const std::vector<uint32_t>*>> jobs;
    for (const auto& [c, us] : by_capture) jobs.push_back({c, &us});
    const bool ldr = manifest.contains("ldr") && !ro.true_radiance;
    measured_.assign(3 * meas_.size(), 0.0);
    const CaptureFiles files(capture_dir, manifest);
    tbb::parallel_for(size_t(0), jobs.size(), [&](size_t j) {
      const json& cap = manifest["captures"][capture_position.at(jobs[j].first)];
      std::string path;
      const ExrImage img = read_measured_image(files, cap, ldr, cameras.at(capture_view.at(jobs[j].first)), path);
      const int ch[3] = {img.channel("R"), img.channel("G"), img.channel("B")};
      const int nc = int(img.channels.size());
      for (uint32_t u : *jobs[j].second) {
        const PixelKey& px = pixels[meas_[u].pixel];
        if (px.x < 0 || px.y < 0 || px.x >= img.width || px.y >= img.height)
          throw Error(path, "has no pixel (" + std::to_string(px.x) + ", " + std::to_string(px.y) + ") that a sample reads");
        const float* v = &img.pixels[(size_t(px.y) * size_t(img.width) + size_t(px.x)) * size_t(nc)];
        for (int c = 0; c < 3; ++c) {
          if (!std::isfinite(v[ch[c]]))
            throw Error(path, "NaN or Inf at pixel (" + std::to_string(px.x) + ", " + std::to_string(px.y) + ")");
          measured_[3 * size_t(u) + size_t(c)] = v[ch[c]];
        }
      }
    });
    // Each pixel's points: the capture's own camera rays (quadrature 0), or rays through the
    // centres of a q x q grid over its box.
    const size_t per = per_;
    const int spp = int(per_);
    points_.resize(pixels.size() * per);
    tbb::parallel_for(size_t(0), pixels.size(), [&](size_t k) {
      const PixelKey& px = pixels[k];
      const PinholeCamera& cam = cameras.at(px.view);
      const Vec3 eye = cam.center();
      const uint64_t pixel_prefix =
          hash_ids({render_seed_, uint64_t(px.view), uint64_t(px.y) * uint64_t(cam.K.width) + uint64_t(px.x)});
      for (int s = 0; s < spp; ++s) {
          Point& pt = points_[k * per + size_t(s)];
          pt.texels = {};
          double jx, jy;
          if (q_ > 0) {
            jx = ((s % q_) + 0.5) / q_;
            jy = ((s / q_) + 0.5) / q_;
          } else {
            const CameraSample cs = camera_sample(pixel_prefix, s, spp);  // the renderer's
            jx = cs.jx;
            jy = cs.jy;
          }
          const double u = px.x - 0.5 + jx, v = px.y - 0.5 + jy;
          const auto sp = scene_->intersect(eye, cam.ray_direction(u, v));
          if (!sp) continue;
          pt.texels = map.weights(*sp);
          const Vec3 wo = glm::normalize(eye - sp->p);
          for (int c = 0; c < 3; ++c) {
            pt.p[c] = float(sp->p[c]);
            pt.t[c] = float(sp->mesh_frame.t[c]);
            pt.b[c] = float(sp->mesh_frame.b[c]);
            pt.n[c] = float(sp->mesh_frame.n[c]);
            pt.h[c] = float(sp->horizon[c]);
            pt.wo[c] = float(wo[c]);
          }
          // Normalised weights: the blend's values are the weighted mean of its texels'.
          double total = 0;
          for (int m = 0; m < pt.texels.n; ++m) total += pt.texels.w[m];
          for (int m = 0; m < pt.texels.n; ++m) pt.texels.w[m] /= total;
        }
    });
    pixel_count_ = pixels.size();
    all_pixels_.resize(pixel_count_);
    for (uint32_t k = 0; k < pixel_count_; ++k) all_pixels_[k] = k;
    // Each point's blended lobes: a fit's lobe counts do not change in the refinement.
    lobe_first_.assign(points_.size() + 1, 0);
    for (size_t k = 0; k < points_.size(); ++k) {
      uint32_t lobes = 0;
      for (int m = 0; m < points_[k].texels.n; ++m) lobes += uint32_t(base.texels[points_[k].texels.idx[m]].lobes);
      lobe_first_[k + 1] = lobe_first_[k] + lobes;
    }
    // Which texels shade each pixel, which measurements each texel changes, and a colouring in
    // which no two texels of one colour shade the same pixel (greedy, in texel order): texels
    // of one colour change disjoint measurements, so each one's step is judged exactly.
    std::vector<std::vector<uint32_t>> pixel_texels(pixels.size());
    texel_pixels_.assign(sf_.texels.size(), {});
    auto& texel_pixels = texel_pixels_;
    for (size_t k = 0; k < pixels.size(); ++k) {
      auto& ts = pixel_texels[k];
      for (size_t j = k * per; j < (k + 1) * per; ++j)
        for (int m = 0; m < points_[j].texels.n; ++m) ts.push_back(points_[j].texels.idx[m]);
      std::sort(ts.begin(), ts.end());
      ts.erase(std::unique(ts.begin(), ts.end()), ts.end());
      for (uint32_t t : ts) texel_pixels[t].push_back(uint32_t(k));
    }
    pixel_meas_.assign(pixels.size(), {});
    auto& pixel_meas = pixel_meas_;
    for (uint32_t u = 0; u < meas_.size(); ++u) pixel_meas[meas_[u].pixel].push_back(u);
    mesh_ = mesh_normals(sf_);
    texel_meas_.resize(sf_.texels.size());
    colour_.assign(sf_.texels.size(), -1);
    for (size_t t = 0; t < sf_.texels.size(); ++t) {
      for (uint32_t p : texel_pixels[t]) texel_meas_[t].insert(texel_meas_[t].end(), pixel_meas[p].begin(), pixel_meas[p].end());
      if (!valid_[t]) continue;
      std::vector<char> used(size_t(colours_) + 1, 0);
      for (uint32_t p : texel_pixels[t])
        for (uint32_t o : pixel_texels[p])
          if (colour_[o] >= 0) used[size_t(colour_[o])] = 1;
      int c = 0;
      while (used[size_t(c)]) ++c;
      colour_[t] = c;
      colours_ = std::max(colours_, c + 1);
    }
    if (progress)
      std::fprintf(stderr, "refine: %zu samples read from %zu pixels, %zu points (%s)\n", samples_.size(), pixels.size(),
                   points_.size(),
                   q_ > 0 ? (std::to_string(q_) + " x " + std::to_string(q_) + " per pixel").c_str()
                          : (std::to_string(per_) + " per pixel: the capture's camera rays").c_str());
  }

  const fit::SamplesFile& samples_file() const { return sf_; }
  int colours() const { return colours_; }
  int colour(size_t texel) const { return colour_[texel]; }
  const std::vector<uint32_t>& texel_meas(size_t texel) const { return texel_meas_[texel]; }
  // The tone error of measurement u under model pixels (3 channels), and whether it is a check view's.
  double meas_error(const double* model_rgb, size_t u) const {
    double sum = 0;
    for (int c = 0; c < 3; ++c) {
      const double r = tone_residual(u, c, model_rgb[c]);
      sum += r * r;
    }
    return sum;
  }
  // Measurement u's residual in channel c against model radiance v: tone(measured) - tone(v).
  double tone_residual(size_t u, int c, double v) const { return tone_.tone(measured_[3 * u + size_t(c)]) - tone_.tone(v); }
  bool meas_check(size_t u) const { return meas_[u].check; }
  // Bit c set where the tone's slope at model radiance rgb[c] is not 0 (below the clip).
  uint8_t live_channels(const double* rgb) const {
    uint8_t bits = 0;
    for (int c = 0; c < 3; ++c)
      if (rgb[c] > 0 && rgb[c] < tone_.peak_radiance) bits = uint8_t(bits | 1 << c);
    return bits;
  }
  const std::vector<ReadSample>& samples() const { return samples_; }
  size_t pixels() const { return pixel_count_; }
  size_t points() const { return points_.size(); }
  bool valid(size_t texel) const { return valid_[texel]; }

  // Every sample's model read (reflectance, 3 per sample) under the texels' parameters.
  // Per point, what every lamp shares under the texels' parameters: the shading frame,
  // rho_d / pi of the blend, and each blended lobe's axis s = C * wo (its value
  // w max(0, s . wi)^n, as Lafortune::eval).
  struct PointShading {
    double t[3], b[3], n[3];
    double wo[3];  // the direction to the camera in the shading frame
    double rho[3];
    uint32_t first = 0;
    uint8_t lobes = 0;
    bool black = true;  // no texel, or the viewer below the shading horizon
  };
  struct ShadedLobe {
    double s[3], n, min_base, w;
  };
  struct Shaded {
    std::vector<PointShading> points;
    std::vector<ShadedLobe> lobes;
  };
  // The shading of every point under the texels' parameters.
  Shaded shade(const std::vector<fit::Params>& params) const {
    Shaded sd;
    sd.points.resize(points_.size());
    sd.lobes.resize(lobe_first_.back());
    shade_pixels(params, all_pixels_, sd);
    return sd;
  }
  // The same for the points of some pixels only, in place (the others are left as they are).
  void shade_pixels(const std::vector<fit::Params>& params, const std::vector<uint32_t>& pixel_ids, Shaded& sd) const {
    std::vector<Lafortune> brdf;
    std::vector<glm::dquat> quat;
    maps(params, brdf, quat);
    const size_t per = per_;
    tbb::parallel_for(size_t(0), pixel_ids.size(), [&](size_t j) {
      for (size_t k = size_t(pixel_ids[j]) * per, end = k + per; k < end; ++k) {
        sd.points[k] = shade_point(points_[k], brdf, quat, kNoTexel, Lafortune{}, glm::dquat(1, 0, 0, 0),
                                   sd.lobes.data() + lobe_first_[k], int(lobe_first_[k + 1] - lobe_first_[k]));
        sd.points[k].first = lobe_first_[k];
      }
    });
  }
  // The maps as the evaluation builds them (fitted_shading): each valid texel's BRDF and the
  // rotation from its mesh normal to its fitted normal, as a quaternion (TexelMap blends those).
  void maps(const std::vector<fit::Params>& params, std::vector<Lafortune>& brdf, std::vector<glm::dquat>& quat) const {
    brdf.assign(params.size(), Lafortune{});
    quat.assign(params.size(), glm::dquat(1, 0, 0, 0));
    tbb::parallel_for(size_t(0), params.size(), [&](size_t i) {
      if (!valid_[i]) return;
      brdf[i] = params[i].reflectance().lafortune;
      quat[i] = texel_quat(i, params[i]);
    });
  }
  const std::vector<uint32_t>& texel_pixels(size_t texel) const { return texel_pixels_[texel]; }

  // Adds point pt's radiance under lamp, shaded by sh (its lobes at `lobes`), to px.
  // Returns the irradiance factor E (0 where the lamp does not light the point) and, when wi
  // is given, the lamp's direction in the shading frame.
  static double add_radiance(const Point& pt, const PointShading& sh, const ShadedLobe* lobes, const Lamp& lamp, double* px,
                             double* wi = nullptr) {
    if (sh.black) return 0;
    const double dx = lamp.position.x - pt.p[0], dy = lamp.position.y - pt.p[1], dz = lamp.position.z - pt.p[2];
    const double d2 = dx * dx + dy * dy + dz * dz, inv = 1.0 / std::sqrt(d2);
    const double wx = dx * inv, wy = dy * inv, wz = dz * inv;
    const double cos_h = wx * pt.h[0] + wy * pt.h[1] + wz * pt.h[2];
    const double cz = wx * sh.n[0] + wy * sh.n[1] + wz * sh.n[2];
    if (!(cos_h > 0 && cz > 0)) return 0;
    const double cx = wx * sh.t[0] + wy * sh.t[1] + wz * sh.t[2], cy = wx * sh.b[0] + wy * sh.b[1] + wz * sh.b[2];
    if (wi) {
      wi[0] = cx;
      wi[1] = cy;
      wi[2] = cz;
    }
    double spec = 0;
    for (int l = 0; l < sh.lobes; ++l) {
      const ShadedLobe& lb = lobes[l];
      const double base = lb.s[0] * cx + lb.s[1] * cy + lb.s[2] * cz;
      if (base > lb.min_base) spec += lb.w * Lafortune::lobe_power(base, lb.n);
    }
    const double e = cz * lamp.intensity / d2;
    for (int ch = 0; ch < 3; ++ch) px[ch] += (sh.rho[ch] + spec) * e;
    return e;
  }

  // Texel t's rotation of the mesh frame under parameters p, as fitted_shading and TexelMap make it.
  glm::dquat texel_quat(size_t t, const fit::Params& p) const {
    return glm::quat_cast(normal_rotation(mesh_[t], fitted_normal(sf_.texels[t], p)));
  }
  // Point pt's shading when its texels have BRDFs brdf[] and rotations quat[] (indexed by
  // texel), texel t's replaced by (f, q): lobes into `lobes` (kLocalLobes at most).
  // At most `cap` lobes. t = kNoTexel: every texel as brdf[] and quat[] hold it.
  static constexpr int kLocalLobes = 4 * Lafortune::kMaxLobes;
  static constexpr uint32_t kNoTexel = UINT32_MAX;
  PointShading shade_point(const Point& pt, const std::vector<Lafortune>& brdf, const std::vector<glm::dquat>& quat,
                           uint32_t t, const Lafortune& f, const glm::dquat& qt, ShadedLobe* lobes,
                           int cap = kLocalLobes) const {
    PointShading sh{};
    sh.black = true;
    if (pt.texels.n == 0) return sh;
    auto quat_of = [&](int m) -> const glm::dquat& { return pt.texels.idx[m] == t ? qt : quat[pt.texels.idx[m]]; };
    const glm::dmat3 R = pt.texels.nearest || pt.texels.n == 1 ? glm::mat3_cast(glm::normalize(quat_of(0)))
                                                               : blend_rotations(pt.texels.w, pt.texels.n, quat_of);
    const Vec3 tt = R * Vec3(pt.t[0], pt.t[1], pt.t[2]), b = R * Vec3(pt.b[0], pt.b[1], pt.b[2]),
               n = R * Vec3(pt.n[0], pt.n[1], pt.n[2]), wo_world(pt.wo[0], pt.wo[1], pt.wo[2]);
    const Vec3 wo(glm::dot(wo_world, tt), glm::dot(wo_world, b), glm::dot(wo_world, n));
    if (!(wo.z > 0)) return sh;
    sh.black = false;
    for (int c = 0; c < 3; ++c) {
      sh.t[c] = tt[c];
      sh.b[c] = b[c];
      sh.n[c] = n[c];
      sh.wo[c] = wo[c];
      sh.rho[c] = 0;
    }
    int at = 0;
    for (int m = 0; m < pt.texels.n; ++m) {
      const Lafortune& fm = pt.texels.idx[m] == t ? f : brdf[pt.texels.idx[m]];
      const double w = pt.texels.w[m];
      for (int c = 0; c < 3; ++c) sh.rho[c] += w * fm.rho_d[c] * (1.0 / std::numbers::pi);
      const Lafortune::LobeAxes ax = fm.axes(wo);
      for (int l = 0; l < fm.lobe_count && at < cap; ++l)
        lobes[at++] = {{ax.s[l].x, ax.s[l].y, ax.s[l].z}, fm.lobes[l].n, ax.min_base[l], w};
    }
    sh.lobes = uint8_t(at);
    return sh;
  }

  // Texel t's block of the objective with every other texel held: for each of its training
  // measurements, the part of the pixel its points do not touch (fixed) and the points it does.
  struct Block {
    std::vector<uint32_t> meas;    // training measurements t changes
    std::vector<double> fixed;     // 3 each: radiance sum of the points t does not shade
    std::vector<uint32_t> first;   // per measurement: its first entry in `points`
    std::vector<uint32_t> points;  // per measurement: indices into `shaded` of the points t shades
    std::vector<uint32_t> shaded;  // the points t shades
    std::vector<double> weight;    // per shaded point: t's weight in its blend
  };
  // A (measurement, point) pair of a block where the lamp lights the point: what the BRDF
  // part of the Jacobian needs (d pixel / d f_t = factor, f_t at wi, wo in the shading frame).
  struct BlockPair {
    uint32_t meas;  // index into Block::meas
    double wi[3], wo[3], factor;
  };
  Block block(uint32_t t, const Shaded& sd) const {
    Block bk;
    const size_t per = per_;
    for (uint32_t k : texel_pixels_[t]) {
      std::vector<uint32_t> mine, others;
      for (size_t j = size_t(k) * per; j < size_t(k + 1) * per; ++j) {
        bool has = false;
        for (int m = 0; m < points_[j].texels.n; ++m) has = has || points_[j].texels.idx[m] == t;
        if (has) {
          mine.push_back(uint32_t(bk.shaded.size()));
          bk.shaded.push_back(uint32_t(j));
          double w = 0;
          for (int m = 0; m < points_[j].texels.n; ++m)
            if (points_[j].texels.idx[m] == t) w += points_[j].texels.w[m];
          bk.weight.push_back(points_[j].texels.nearest ? 1.0 : w);
        } else {
          others.push_back(uint32_t(j));
        }
      }
      for (uint32_t u : pixel_meas_[k]) {
        if (meas_[u].check) continue;
        double px[3] = {0, 0, 0};
        for (uint32_t j : others)
          add_radiance(points_[j], sd.points[j], sd.lobes.data() + sd.points[j].first, lamps_[meas_[u].capture], px);
        bk.meas.push_back(u);
        bk.fixed.insert(bk.fixed.end(), px, px + 3);
        bk.first.push_back(uint32_t(bk.points.size()));
        bk.points.insert(bk.points.end(), mine.begin(), mine.end());
      }
    }
    bk.first.push_back(uint32_t(bk.points.size()));
    return bk;
  }
  // The block's tone residuals (3 per measurement) with texel t's BRDF f and rotation qt.
  // With pairs and tone_slope: every lit (measurement, point) pair, and per residual
  // d tone / d pixel radiance (0 where the tone clips).
  void block_residuals(const Block& bk, uint32_t t, const std::vector<Lafortune>& brdf, const std::vector<glm::dquat>& quat,
                       const Lafortune& f, const glm::dquat& qt, double* r, std::vector<BlockPair>* pairs = nullptr,
                       double* tone_slope = nullptr) const {
    if (pairs) pairs->clear();
    const double inv_per = 1.0 / double(per_);
    thread_local std::vector<PointShading> sh;
    thread_local std::vector<ShadedLobe> lobes;
    sh.resize(bk.shaded.size());
    lobes.resize(bk.shaded.size() * kLocalLobes);
    for (size_t a = 0; a < bk.shaded.size(); ++a)
      sh[a] = shade_point(points_[bk.shaded[a]], brdf, quat, t, f, qt, lobes.data() + a * kLocalLobes);
    for (size_t i = 0; i < bk.meas.size(); ++i) {
      const uint32_t u = bk.meas[i];
      double px[3] = {bk.fixed[3 * i], bk.fixed[3 * i + 1], bk.fixed[3 * i + 2]};
      for (uint32_t a = bk.first[i]; a < bk.first[i + 1]; ++a) {
        const uint32_t k = bk.points[a];
        BlockPair bp;
        const double e = add_radiance(points_[bk.shaded[k]], sh[k], lobes.data() + size_t(k) * kLocalLobes,
                                      lamps_[meas_[u].capture], px, bp.wi);
        if (pairs && e > 0) {
          bp.meas = uint32_t(i);
          for (int c = 0; c < 3; ++c) bp.wo[c] = sh[k].wo[c];
          bp.factor = e * bk.weight[k] * inv_per;
          pairs->push_back(bp);
        }
      }
      for (int c = 0; c < 3; ++c) {
        const double v = px[c] * inv_per;
        r[3 * i + size_t(c)] = tone_residual(u, c, v);
        if (tone_slope)
          tone_slope[3 * i + size_t(c)] = v > 0 && v < tone_.peak_radiance ? 1.0 / tone_.peak_radiance : 0.0;
      }
    }
  }

  // The model's radiance of measurements us (3 each) into pixels.
  // compact: the j-th measurement's values at pixels[3 j] instead of pixels[3 us[j]].
  void model_pixels(const Shaded& sd, const std::vector<uint32_t>& us, std::vector<double>& pixels,
                    bool compact = false) const {
    const size_t per = per_;
    const double inv_per = 1.0 / double(per);
    tbb::parallel_for(tbb::blocked_range<size_t>(0, us.size(), 256), [&](const tbb::blocked_range<size_t>& r) {
      for (size_t j = r.begin(); j != r.end(); ++j) {
        const size_t u = us[j];
        const Lamp& lamp = lamps_[meas_[u].capture];
        double px[3] = {0, 0, 0};
        for (size_t k = size_t(meas_[u].pixel) * per, end = k + per; k < end; ++k)
          add_radiance(points_[k], sd.points[k], sd.lobes.data() + sd.points[k].first, lamp, px);
        for (int ch = 0; ch < 3; ++ch) pixels[3 * (compact ? j : u) + size_t(ch)] = px[ch] * inv_per;
      }
    });
  }

  // Sample s's read of the model's pixels in channel ch, in reflectance.
  double read(const std::vector<double>& pixels, size_t s, int ch) const {
    const ReadSample& rs = samples_[s];
    double v = 0;
    for (int c = 0; c < 4; ++c) v += rs.weight[c] * pixels[3 * size_t(rs.meas[c]) + size_t(ch)];
    return v * rs.scale;
  }
  // Every sample's read.
  void model_reads(Model& m) const {
    m.reads.assign(3 * samples_.size(), 0.0);
    tbb::parallel_for(size_t(0), samples_.size(), [&](size_t s) {
      for (int ch = 0; ch < 3; ++ch) m.reads[3 * s + size_t(ch)] = read(m.pixels, s, ch);
    });
  }

  Model reads(const std::vector<fit::Params>& params) const {
    const Shaded sd = shade(params);
    Model out;
    out.pixels.assign(3 * meas_.size(), 0.0);
    model_pixels(sd, all_meas_, out.pixels);
    model_reads(out);
    return out;
  }

  // sum over the measured (capture, pixel) pairs (which: 0 all, 2 those of check views) and
  // channels of (tone(measured) - tone(model))^2, the evaluation's tone convention (clipped at
  // its white): what PSNR sees, in a fixed order.
  double tone_objective(const Model& m, int which = 0) const {
    double sum = 0;
    for (size_t u = 0; u < meas_.size(); ++u) {
      if (which == 2 && !meas_[u].check) continue;
      for (int c = 0; c < 3; ++c) {
        const double r = tone_residual(u, c, m.pixels[3 * u + size_t(c)]);
        sum += r * r;
      }
    }
    return sum;
  }
  double check_objective(const Model& m) const { return tone_objective(m, 2); }
  // The training measurements' tone residuals under m (3 each; 0 for the check views'), what
  // the joint step fits.
  void training_residuals(const Model& m, std::vector<double>& r) const {
    r.assign(3 * meas_.size(), 0.0);
    for (size_t u = 0; u < meas_.size(); ++u) {
      if (meas_[u].check) continue;
      for (int c = 0; c < 3; ++c)
        r[3 * u + size_t(c)] = tone_residual(u, c, m.pixels[3 * u + size_t(c)]);
    }
  }
  // The model's pixels (no reads) under params.
  Model model_of(const std::vector<fit::Params>& params) const {
    const Shaded sd = shade(params);
    Model out;
    out.pixels.assign(3 * meas_.size(), 0.0);
    model_pixels(sd, all_meas_, out.pixels);
    return out;
  }
 private:
  fit::SamplesFile sf_;
  int q_;               // points per pixel side, 0: the capture's own camera rays
  size_t per_ = 0;      // points per pixel
  uint64_t render_seed_ = 0;
  int check_every_ = 0;
  ToneConvention tone_;
  std::unique_ptr<Scene> scene_;
  std::vector<Lamp> lamps_;
  std::vector<bool> valid_;
  std::vector<ReadSample> samples_;
  std::vector<Measurement> meas_;
  std::vector<uint32_t> all_meas_;  // 0 .. meas_.size()
  std::vector<std::vector<uint32_t>> texel_meas_;  // per texel: the measurements its parameters change
  std::vector<int> colour_;  // per texel (-1: not fitted)
  std::vector<std::vector<uint32_t>> texel_pixels_;  // per texel: the pixels whose points it shades
  std::vector<std::vector<uint32_t>> pixel_meas_;    // per pixel: its measurements (one per capture)
  std::vector<Vec3> mesh_;                           // per texel: its mesh normal
  std::vector<uint32_t> all_pixels_;  // 0 .. pixel_count_
  std::vector<uint32_t> lobe_first_;  // per point: its first blended lobe (lobe counts are fixed)
  int colours_ = 0;
  std::vector<double> measured_;  // radiance, 3 per measurement
  std::vector<Point> points_;
  size_t pixel_count_ = 0;
};

// The per-texel model a texel's refit uses: its own lobes and normal, the full layout.
fit::ModelSpec texel_model(const fit::FitSettings& s, const fit::TexelFit& t) {
  fit::ModelSpec m = s.model;
  m.lobes = t.lobes;
  m.normals = t.normals;
  m.project_diffuse = false;
  return m;
}

// A texel's LM start: its model's box, its parameters packed and clamped into it, and a lobe
// its training samples td do not see (below half its peak at every sample, as sharing counts
// it) held: the reads say nothing about it, and it is what the per-texel step (or sharing)
// made of it.
struct TexelStart {
  fit::ModelSpec m;
  opt::BoxBounds box;
  std::vector<double> x0;
};
TexelStart texel_start(const fit::FitSettings& s, const fit::TexelFit& fit, const fit::Params& cur, const fit::TexelData& td) {
  TexelStart st{texel_model(s, fit), {}, {}};
  s.bounds.lower_upper(st.m, st.box.lo, st.box.hi);
  st.x0.resize(size_t(st.m.dim()));
  fit::pack(st.m, cur, st.x0.data());
  for (int d = 0; d < st.m.dim(); ++d) st.x0[size_t(d)] = std::clamp(st.x0[size_t(d)], st.box.lo[size_t(d)], st.box.hi[size_t(d)]);
  const std::vector<double> coverage = fit::lobe_coverage(cur, td);
  for (int l = 0; l < st.m.lobes; ++l)
    if (td.size() == 0 || coverage[size_t(l)] < fit::kShareCoverage)
      for (int d = st.m.lobe_offset(l); d < st.m.lobe_offset(l) + 4; ++d) st.box.lo[size_t(d)] = st.box.hi[size_t(d)] = st.x0[size_t(d)];
  return st;
}

// Each texel refitted by LM from its current parameters to its samples' targets (3 per sample).
void refit_texels(const Problem& pb, const std::vector<fit::TexelFit>& fits, const std::vector<fit::Params>& cur,
                  const std::vector<double>& targets, const fit::FitSettings& s,
                  const std::vector<std::vector<uint32_t>>& by_texel, const std::vector<uint32_t>& which,
                  std::vector<fit::Params>& out) {
  opt::LmSettings lm = s.lm;
  lm.max_iterations = s.refine.lm_iterations;
  tbb::parallel_for(size_t(0), which.size(), [&](size_t j) {
    const size_t i = which[j];
    if (!pb.valid(i) || by_texel[i].empty()) return;
    fit::TexelData td;
    td.id = fits[i].id;
    td.reserve(by_texel[i].size());
    double mean_square = 0;
    for (uint32_t k : by_texel[i]) {
      const ReadSample& rs = pb.samples()[k];
      if (rs.check) continue;
      td.add(rs.wi, rs.wo, &targets[3 * size_t(k)]);
      td.weight.push_back(rs.weight_fit);
      mean_square += rs.weight_fit * rs.weight_fit;
    }
    // The objective's weights, normalised to a mean square of 1 (the unweighted scale).
    const double norm = 1.0 / std::sqrt(mean_square / double(td.size()));
    for (double& w : td.weight) w *= norm;
    const TexelStart st = texel_start(s, fits[i], cur[i], td);
    fit::Objective obj(td, st.m);
    const opt::RunRecord run = opt::levenberg_marquardt(
        [&](const double* x, double* r, double* J) { obj.residuals(x, r, J); }, 3 * int(td.size()), st.box, st.x0, lm);
    fit::Params p = fit::unpack(st.m, run.x.data());
    p.lobe_count = st.m.lobes;
    out[i] = p;
  });
}

// Every valid texel's BRDF and rotation under params: what the blocks hold fixed.
struct HeldMaps {
  std::vector<Lafortune> brdf;
  std::vector<glm::dquat> quat;
  HeldMaps(const Problem& pb, const std::vector<fit::Params>& params) { pb.maps(params, brdf, quat); }
};

// Texel t's least-squares problem on its block of the pixel objective: the tone residuals of
// its training measurements with every other texel held (at `held`, sd their shading), over
// its own model's parameters (a lobe its samples do not see held, as in the relaxed step).
// The Jacobian's BRDF columns are analytic (the fitter's derivatives of f_t at each lit
// point's directions, the shading frames held); the normal's two by forward differences
// (they turn the blended frames).
struct PixelBlock {
  const Problem& pb;
  const HeldMaps& held;
  uint32_t t;
  Problem::Block bk;
  fit::ModelSpec m, brdf_model;
  opt::BoxBounds box;
  std::vector<double> x0;
  size_t rows = 0;

  PixelBlock(const Problem& pb_, const HeldMaps& held_, uint32_t texel, const fit::TexelFit& fit, const fit::Params& cur,
             const Problem::Shaded& sd, const fit::FitSettings& s, const std::vector<uint32_t>& samples)
      : pb(pb_), held(held_), t(texel), bk(pb_.block(texel, sd)) {
    rows = 3 * bk.meas.size();
    fit::TexelData td;  // its training samples: which lobes they see
    for (uint32_t k : samples) {
      const ReadSample& rs = pb.samples()[k];
      if (!rs.check) td.add(rs.wi, rs.wo, rs.measured);
    }
    TexelStart st = texel_start(s, fit, cur, td);
    m = st.m;
    box = std::move(st.box);
    x0 = std::move(st.x0);
    brdf_model = m;
    brdf_model.normals = false;
  }
  bool held_dim(int d) const { return box.lo[size_t(d)] == box.hi[size_t(d)]; }
  fit::Params params(const double* x) const {
    fit::Params p = fit::unpack(m, x);
    p.lobe_count = m.lobes;
    return p;
  }
  void residuals(const double* x, double* r, std::vector<Problem::BlockPair>* pairs = nullptr, double* slope = nullptr) const {
    const fit::Params p = params(x);
    pb.block_residuals(bk, t, held.brdf, held.quat, p.reflectance().lafortune, pb.texel_quat(t, p), r, pairs, slope);
  }
  // r and, when J is given, d r / d x (column-major rows x dim; held columns 0).
  void jacobian(const double* x, double* r, double* J) const {
    if (!J) {
      residuals(x, r);
      return;
    }
    thread_local std::vector<Problem::BlockPair> pairs;
    thread_local std::vector<double> slope, fr, fj, xd, rd;
    slope.resize(rows);
    residuals(x, r, &pairs, slope.data());
    std::fill(J, J + rows * size_t(m.dim()), 0.0);
    const int dim_brdf = brdf_model.dim();
    if (!pairs.empty()) {
      fit::TexelData at;
      at.reserve(pairs.size());
      const double zero[3] = {0, 0, 0};
      for (const Problem::BlockPair& bp : pairs) at.add(bp.wi, bp.wo, zero);
      const fit::Objective obj(at, brdf_model);
      const size_t np = 3 * pairs.size();
      fr.resize(np);
      fj.resize(np * size_t(dim_brdf));
      obj.residuals(x, fr.data(), fj.data());  // -f_t and -d f_t / d x at the pairs
      for (int d = 0; d < dim_brdf; ++d) {
        if (held_dim(d)) continue;
        double* col = J + size_t(d) * rows;
        const double* dj = fj.data() + size_t(d) * np;
        for (size_t q = 0; q < pairs.size(); ++q)
          for (int c = 0; c < 3; ++c) {
            const size_t row = 3 * size_t(pairs[q].meas) + size_t(c);
            col[row] += slope[row] * pairs[q].factor * dj[3 * q + size_t(c)];
          }
      }
    }
    xd.resize(size_t(m.dim()));
    rd.resize(rows);
    for (int d = dim_brdf; d < m.dim(); ++d) {
      if (held_dim(d)) continue;
      double* col = J + size_t(d) * rows;
      std::copy(x, x + m.dim(), xd.begin());
      double h = 1e-6 * std::max(1.0, std::abs(x[d]));
      if (xd[size_t(d)] + h > box.hi[size_t(d)]) h = -h;
      xd[size_t(d)] += h;
      residuals(xd.data(), rd.data());
      for (size_t i = 0; i < rows; ++i) col[i] = (rd[i] - r[i]) / h;
    }
  }
};

// Each texel of `which` refitted by LM on its block of the pixel objective (every other
// texel held at cur, sd their shading under cur).
void refit_texels_on_pixels(const Problem& pb, const std::vector<fit::TexelFit>& fits, const std::vector<fit::Params>& cur,
                            const Problem::Shaded& sd, const fit::FitSettings& s,
                            const std::vector<std::vector<uint32_t>>& by_texel, const std::vector<uint32_t>& which,
                            std::vector<fit::Params>& out) {
  opt::LmSettings lm = s.lm;
  lm.max_iterations = s.refine.pixel_lm_iterations;
  const HeldMaps held(pb, cur);
  tbb::parallel_for(size_t(0), which.size(), [&](size_t j) {
    const uint32_t t = which[j];
    if (!pb.valid(t) || by_texel[t].empty()) return;
    const PixelBlock block(pb, held, t, fits[t], cur[t], sd, s, by_texel[t]);
    if (block.rows == 0) return;
    const opt::RunRecord run = opt::levenberg_marquardt(
        [&](const double* x, double* r, double* J) { block.jacobian(x, r, J); }, int(block.rows), block.box, block.x0, lm);
    out[t] = block.params(run.x.data());
  });
}


// The keep rule: the measurements us[0 .. n) that a texel's step changes fit better under the
// trial (after(i, us[i]): the trial's pixel, 3 values) than under `before`, and their check
// views' part no worse.
template <class After>
bool fits_better(const Problem& pb, const Model& before, const uint32_t* us, size_t n, After&& after) {
  double e_before = 0, e_after = 0, check_before = 0, check_after = 0;
  for (size_t i = 0; i < n; ++i) {
    const uint32_t u = us[i];
    const double e0 = pb.meas_error(before.pixels.data() + 3 * size_t(u), u), e1 = pb.meas_error(after(i, u), u);
    e_before += e0;
    e_after += e1;
    if (pb.meas_check(u)) {
      check_before += e0;
      check_after += e1;
    }
  }
  return e_after < e_before && check_after <= check_before;
}

// The joint step: Levenberg-Marquardt over every texel's parameters at once on the pixel
// objective (training measurements). Each texel's block Jacobian (PixelBlock: exactly
// d r / d x_t, every other texel held) is one column block of the whole problem's J, so J is
// stored as those blocks (float) and never assembled; the damped normal equations
// (J^T J + lambda diag(J^T J)) dx = -J^T r are solved by conjugate gradients, preconditioned
// by the blocks' own J_t^T J_t (block Jacobi). J v scatters each texel's block into its
// measurements' rows colour by colour (texels of one colour share no measurement), so every
// product is in a fixed order whatever the thread count.
struct JointSystem {
  // How one column of a texel's block is stored (it is 3 rows per measurement): every row;
  // one value per measurement in one channel's rows, the others 0 (a diffuse albedo's); one
  // value per measurement in each channel the tone does not clip there (a grey lobe's); none.
  enum class Layout : uint8_t { full, red, green, blue, grey, zero };
  struct TexelColumns {
    uint32_t texel = 0;
    size_t first = 0;  // its first entry in the packed step
    int dim = 0;
    fit::ModelSpec m;
    std::vector<double> x0, lo, hi;
    std::vector<uint32_t> meas;  // the block's training measurements
    std::vector<Layout> layout;  // per column
    std::vector<size_t> offset;  // per column: its first value
    std::vector<float> values;
    Eigen::MatrixXd JtJ;  // dim x dim
  };
  std::vector<TexelColumns> cols;
  std::vector<std::vector<size_t>> of_colour;  // per colour: indices into cols
  std::vector<uint8_t> live;                   // per measurement: bit c set where the tone's slope in channel c is not 0
  size_t unknowns = 0, entries = 0;

  JointSystem(const Problem& pb, const std::vector<fit::TexelFit>& fits, const std::vector<fit::Params>& cur,
              const Problem::Shaded& sd, const Model& model, const fit::FitSettings& s,
              const std::vector<std::vector<uint32_t>>& by_texel) {
    const HeldMaps held(pb, cur);
    live.resize(model.pixels.size() / 3);
    for (size_t u = 0; u < live.size(); ++u) live[u] = pb.live_channels(model.pixels.data() + 3 * u);
    std::vector<uint32_t> texels;
    for (uint32_t t = 0; t < cur.size(); ++t)
      if (pb.valid(t) && !by_texel[t].empty() && pb.colour(t) >= 0) texels.push_back(t);
    cols.resize(texels.size());
    tbb::parallel_for(size_t(0), texels.size(), [&](size_t j) {
      const uint32_t t = texels[j];
      const PixelBlock block(pb, held, t, fits[t], cur[t], sd, s, by_texel[t]);
      TexelColumns& c = cols[j];
      c.texel = t;
      c.m = block.m;
      c.dim = block.m.dim();
      c.x0 = block.x0;
      c.lo = block.box.lo;
      c.hi = block.box.hi;
      c.meas = block.bk.meas;
      c.layout.assign(size_t(c.dim), Layout::zero);
      c.offset.assign(size_t(c.dim), 0);
      c.JtJ = Eigen::MatrixXd::Zero(c.dim, c.dim);
      if (block.rows == 0) return;
      thread_local std::vector<double> r, J;
      thread_local std::vector<float> Jf;
      r.resize(block.rows);
      J.resize(block.rows * size_t(c.dim));
      block.jacobian(c.x0.data(), r.data(), J.data());
      Jf.assign(J.begin(), J.end());
      const Eigen::Map<const Eigen::MatrixXf> M(Jf.data(), Eigen::Index(block.rows), c.dim);
      c.JtJ = (M.transpose() * M).cast<double>();
      const size_t n = c.meas.size();
      for (int d = 0; d < c.dim; ++d) {
        const float* col = Jf.data() + size_t(d) * block.rows;
        bool zero = true, only[3] = {true, true, true}, grey = true;
        for (size_t i = 0; i < n; ++i) {
          const uint8_t lv = live[c.meas[i]];
          float shared = 0;
          bool have = false;
          for (int ch = 0; ch < 3; ++ch) {
            const float v = col[3 * i + size_t(ch)];
            if (v != 0) {
              zero = false;
              for (int o = 0; o < 3; ++o) only[o] = only[o] && o == ch;
            }
            if (!(lv >> ch & 1)) {
              grey = grey && v == 0;
            } else if (!have) {
              shared = v;
              have = true;
            } else {
              grey = grey && v == shared;
            }
          }
        }
        c.offset[size_t(d)] = c.values.size();
        if (zero) continue;
        if (only[0] || only[1] || only[2]) {
          const int ch = only[0] ? 0 : only[1] ? 1 : 2;
          c.layout[size_t(d)] = Layout(int(Layout::red) + ch);
          for (size_t i = 0; i < n; ++i) c.values.push_back(col[3 * i + size_t(ch)]);
        } else if (grey) {
          c.layout[size_t(d)] = Layout::grey;
          for (size_t i = 0; i < n; ++i) {
            float v = 0;
            for (int ch = 0; ch < 3; ++ch)
              if (live[c.meas[i]] >> ch & 1) v = col[3 * i + size_t(ch)];
            c.values.push_back(v);
          }
        } else {
          c.layout[size_t(d)] = Layout::full;
          c.values.insert(c.values.end(), col, col + block.rows);
        }
      }
      c.values.shrink_to_fit();
    });
    for (TexelColumns& c : cols) {
      c.first = unknowns;
      unknowns += size_t(c.dim);
      entries += c.values.size();
    }
    of_colour.assign(size_t(pb.colours()), {});
    for (size_t j = 0; j < cols.size(); ++j) of_colour[size_t(pb.colour(cols[j].texel))].push_back(j);
  }
  // y (3 per measurement) = J v.
  void apply(const std::vector<double>& v, std::vector<double>& y) const {
    std::fill(y.begin(), y.end(), 0.0);
    for (const std::vector<size_t>& colour : of_colour)
      tbb::parallel_for(size_t(0), colour.size(), [&](size_t k) {
        const TexelColumns& c = cols[colour[k]];
        for (int d = 0; d < c.dim; ++d) {
          const double vd = v[c.first + size_t(d)];
          const Layout l = c.layout[size_t(d)];
          if (vd == 0 || l == Layout::zero) continue;
          const float* val = c.values.data() + c.offset[size_t(d)];
          for (size_t i = 0; i < c.meas.size(); ++i) {
            double* yu = y.data() + 3 * size_t(c.meas[i]);
            if (l == Layout::full) {
              for (int ch = 0; ch < 3; ++ch) yu[ch] += double(val[3 * i + size_t(ch)]) * vd;
            } else if (l == Layout::grey) {
              const double e = double(val[i]) * vd;
              for (int ch = 0; ch < 3; ++ch)
                if (live[c.meas[i]] >> ch & 1) yu[ch] += e;
            } else {
              yu[int(l) - int(Layout::red)] += double(val[i]) * vd;
            }
          }
        }
      });
  }
  // g = J^T y.
  void apply_transpose(const std::vector<double>& y, std::vector<double>& g) const {
    tbb::parallel_for(size_t(0), cols.size(), [&](size_t j) {
      const TexelColumns& c = cols[j];
      for (int d = 0; d < c.dim; ++d) {
        const Layout l = c.layout[size_t(d)];
        const float* val = c.values.data() + c.offset[size_t(d)];
        double sum = 0;
        for (size_t i = 0; l != Layout::zero && i < c.meas.size(); ++i) {
          const double* yu = y.data() + 3 * size_t(c.meas[i]);
          if (l == Layout::full) {
            for (int ch = 0; ch < 3; ++ch) sum += double(val[3 * i + size_t(ch)]) * yu[ch];
          } else if (l == Layout::grey) {
            double e = 0;
            for (int ch = 0; ch < 3; ++ch)
              if (live[c.meas[i]] >> ch & 1) e += yu[ch];
            sum += double(val[i]) * e;
          } else {
            sum += double(val[i]) * yu[int(l) - int(Layout::red)];
          }
        }
        g[c.first + size_t(d)] = sum;
      }
    });
  }
  // The damped Gauss-Newton step for residuals r (3 per measurement, 0 where not fitted):
  // conjugate gradients on (J^T J + lambda D) dx = -J^T r, D = diag(J^T J), until the
  // residual norm falls below tolerance x |J^T r| or after max_iterations. Returns the
  // iterations used.
  int solve(const std::vector<double>& r, double lambda, int max_iterations, double tolerance, std::vector<double>& dx) const {
    std::vector<double> g(unknowns), diag(unknowns);
    apply_transpose(r, g);
    double dmax = 0;
    for (const TexelColumns& c : cols)
      for (int d = 0; d < c.dim; ++d) dmax = std::max(dmax, c.JtJ(d, d));
    // Block-Jacobi preconditioner: each texel's damped J_t^T J_t, factored once.
    std::vector<Eigen::LDLT<Eigen::MatrixXd>> pre(cols.size());
    tbb::parallel_for(size_t(0), cols.size(), [&](size_t j) {
      const TexelColumns& c = cols[j];
      Eigen::MatrixXd A = c.JtJ;
      for (int d = 0; d < c.dim; ++d) {
        const double dd = std::max(c.JtJ(d, d), 1e-12 * dmax);
        diag[c.first + size_t(d)] = c.JtJ(d, d) > 0 ? lambda * dd : 0.0;
        A(d, d) = c.JtJ(d, d) > 0 ? A(d, d) + lambda * dd : 1.0;  // a held dim: its row and column are 0
      }
      pre[j].compute(A);
    });
    auto precondition = [&](const std::vector<double>& in, std::vector<double>& out) {
      tbb::parallel_for(size_t(0), cols.size(), [&](size_t j) {
        const TexelColumns& c = cols[j];
        Eigen::VectorXd b(c.dim);
        for (int d = 0; d < c.dim; ++d) b[d] = c.JtJ(d, d) > 0 ? in[c.first + size_t(d)] : 0.0;
        const Eigen::VectorXd z = pre[j].solve(b);
        for (int d = 0; d < c.dim; ++d) out[c.first + size_t(d)] = c.JtJ(d, d) > 0 ? z[d] : 0.0;
      });
    };
    std::vector<double> y(r.size());
    auto normal = [&](const std::vector<double>& v, std::vector<double>& out) {
      apply(v, y);
      apply_transpose(y, out);
      for (size_t i = 0; i < unknowns; ++i) out[i] += diag[i] * v[i];
    };
    auto dot = [](const std::vector<double>& a, const std::vector<double>& b) {
      double s = 0;
      for (size_t i = 0; i < a.size(); ++i) s += a[i] * b[i];
      return s;
    };
    dx.assign(unknowns, 0.0);
    std::vector<double> res(unknowns), z(unknowns), p(unknowns), Ap(unknowns);
    for (size_t i = 0; i < unknowns; ++i) res[i] = -g[i];
    const double stop = tolerance * std::sqrt(dot(res, res));
    precondition(res, z);
    p = z;
    double rz = dot(res, z);
    int it = 0;
    while (it < max_iterations && std::sqrt(dot(res, res)) > stop && rz > 0) {
      normal(p, Ap);
      const double pAp = dot(p, Ap);
      if (!(pAp > 0)) break;
      const double alpha = rz / pAp;
      for (size_t i = 0; i < unknowns; ++i) {
        dx[i] += alpha * p[i];
        res[i] -= alpha * Ap[i];
      }
      precondition(res, z);
      const double rz_next = dot(res, z);
      for (size_t i = 0; i < unknowns; ++i) p[i] = z[i] + (rz_next / rz) * p[i];
      rz = rz_next;
      ++it;
    }
    return it;
  }
  // The parameters x0 + dx, each texel's clamped to its box.
  void step(const std::vector<double>& dx, std::vector<fit::Params>& params) const {
    tbb::parallel_for(size_t(0), cols.size(), [&](size_t j) {
      const TexelColumns& c = cols[j];
      std::vector<double> x(c.x0);
      for (int d = 0; d < c.dim; ++d) x[size_t(d)] = std::clamp(x[size_t(d)] + dx[c.first + size_t(d)], c.lo[size_t(d)], c.hi[size_t(d)]);
      fit::Params p = fit::unpack(c.m, x.data());
      p.lobe_count = c.m.lobes;
      params[c.texel] = p;
    });
  }
};

}  // namespace

namespace {
// Each texel's fitted parameters.
std::vector<fit::Params> params_of(const fit::SurfaceFit& f) {
  std::vector<fit::Params> p(f.texels.size());
  for (size_t i = 0; i < p.size(); ++i) p[i] = f.texels[i].params;
  return p;
}

struct Refinement {
  std::vector<fit::Params> params;
  Model model;
  RefineSummary summary;
};

Refinement run_refinement(const Problem& pb, const fit::SurfaceFit& base, const fit::FitSettings& s, bool progress) {
  Refinement out;
  RefineSummary& sum = out.summary;
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<std::vector<uint32_t>> by_texel(base.texels.size());
  for (size_t k = 0; k < pb.samples().size(); ++k) by_texel[pb.samples()[k].texel].push_back(uint32_t(k));
  std::vector<fit::Params> cur = params_of(base);
  Model model = pb.reads(cur);
  double J = pb.tone_objective(model);
  sum.objective.push_back(J);
  if (progress) std::fprintf(stderr, "refine: start: objective %.6g, check views %.6g\n", J, pb.check_objective(model));
  const double beta = s.refine.relaxation;
  sum.stopped = "iterations";
  Problem::Shaded scratch = pb.shade(cur);
  std::vector<double> targets(model.reads.size(), 0.0);  // a colour's texels' samples' entries are set before use
  std::vector<std::vector<uint32_t>> of_colour(size_t(pb.colours()));
  for (size_t i = 0; i < cur.size(); ++i)
    if (pb.colour(i) >= 0 && !by_texel[i].empty()) of_colour[size_t(pb.colour(i))].push_back(uint32_t(i));
  if (progress) std::fprintf(stderr, "refine: %d colours (texels of one colour shade no pixel in common)\n", pb.colours());
  const int sweeps = s.refine.iterations + s.refine.pixel_sweeps;
  for (int it = 1; it <= sweeps; ++it) {
    // One sweep over the colours: a colour's texels are refitted together (relaxed sweeps: to
    // the targets their point value plus the relaxed read residual under the current maps;
    // pixel sweeps: to their blocks of the pixel objective); each keeps its step only if the
    // measurements it changes (its own alone, in its colour) fit better, and their check
    // views' part no worse.
    const bool on_pixels = it > s.refine.iterations;
    size_t moved = 0;
    double C = pb.check_objective(model);
    for (const std::vector<uint32_t>& texels : of_colour) {
      if (!on_pixels)
        tbb::parallel_for(size_t(0), texels.size(), [&](size_t j) {
        for (uint32_t k : by_texel[texels[j]]) {
          const ReadSample& rs = pb.samples()[k];
          const auto p = fit::predict_sample(cur[rs.texel], rs.wi, rs.wo);
          for (int c = 0; c < 3; ++c)
            targets[3 * k + size_t(c)] = p[size_t(c)] + beta * (rs.measured[c] - pb.read(model.pixels, k, c));
        }
      });
      std::vector<fit::Params> trial = cur;
      std::vector<uint32_t> px;
      for (uint32_t t : texels) px.insert(px.end(), pb.texel_pixels(t).begin(), pb.texel_pixels(t).end());
      std::sort(px.begin(), px.end());
      px.erase(std::unique(px.begin(), px.end()), px.end());
      if (on_pixels) {
        pb.shade_pixels(cur, px, scratch);
        refit_texels_on_pixels(pb, base.texels, cur, scratch, s, by_texel, texels, trial);
      } else {
        refit_texels(pb, base.texels, cur, targets, s, by_texel, texels, trial);
      }
      // The measurements this colour changes, under the trial maps.
      std::vector<uint32_t> us;
      for (uint32_t t : texels) us.insert(us.end(), pb.texel_meas(t).begin(), pb.texel_meas(t).end());
      pb.shade_pixels(trial, px, scratch);
      // The trial's pixels of those measurements, texel by texel in `us` order.
      std::vector<size_t> at(texels.size() + 1, 0);
      for (size_t j = 0; j < texels.size(); ++j) at[j + 1] = at[j] + pb.texel_meas(texels[j]).size();
      std::vector<double> trial_pixels(3 * us.size());
      pb.model_pixels(scratch, us, trial_pixels, /*compact=*/true);
      std::vector<char> keep(texels.size(), 0);
      tbb::parallel_for(size_t(0), texels.size(), [&](size_t j) {
        keep[j] = fits_better(pb, model, us.data() + at[j], at[j + 1] - at[j],
                              [&](size_t i, uint32_t) { return trial_pixels.data() + 3 * (at[j] + i); });
      });
      for (size_t j = 0; j < texels.size(); ++j) {
        if (!keep[j]) continue;
        const uint32_t t = texels[j];
        cur[t] = trial[t];
        for (size_t i = at[j]; i < at[j + 1]; ++i)
          for (int c = 0; c < 3; ++c) model.pixels[3 * size_t(us[i]) + size_t(c)] = trial_pixels[3 * i + size_t(c)];
        ++moved;
      }
    }
    const double Jn = pb.tone_objective(model);
    const double Cn = pb.check_objective(model);
    sum.accepted.push_back(moved > 0);
    sum.objective.push_back(Jn);
    if (progress)
      std::fprintf(stderr, "refine: sweep %d (%s): objective %.6g, check views %.6g -> %.6g, %zu texels moved, %.1f s\n", it,
                   on_pixels ? "pixels" : "relaxed", Jn, C, Cn, moved, seconds_since(t0));
    const double gain = (J - Jn) / J;
    J = Jn;
    if (gain < 1e-4) {
      // Converged: the relaxed sweeps hand over to the pixel sweeps, which end the refinement.
      if (!on_pixels && s.refine.pixel_sweeps > 0) {
        it = s.refine.iterations;
        continue;
      }
      sum.stopped = "converged (objective fell by less than 1e-4 relative in a sweep)";
      break;
    }
  }
  // The joint steps: LM over every texel at once (JointSystem), a step taken only where the
  // whole objective falls and its check views' part does not rise; lambda rises on a refused
  // step and falls on a taken one.
  double lambda = 1;
  for (int it = 1; it <= s.refine.joint_iterations; ++it) {
    const auto ti = std::chrono::steady_clock::now();
    const Problem::Shaded sd = pb.shade(cur);
    const JointSystem js(pb, base.texels, cur, sd, model, s, by_texel);
    std::vector<double> r;
    pb.training_residuals(model, r);
    bool kept = false;
    int cg = 0, tries = 0;
    double Jn = J, C = pb.check_objective(model);
    while (!kept && tries < 4) {
      ++tries;
      std::vector<double> dx;
      cg = js.solve(r, lambda, 60, 1e-2, dx);
      std::vector<fit::Params> step = cur;
      js.step(dx, step);
      // Each texel keeps its part of the step only where the measurements it changes fit
      // better and their check views' part no worse under the step (the sweeps' rule, judged
      // here with its neighbours moved too); twice, the second under the first's survivors.
      std::vector<fit::Params> trial = step;
      Model mt = pb.model_of(trial);
      for (int round = 0; round < 2; ++round) {
        std::vector<char> keep(js.cols.size(), 0);
        tbb::parallel_for(size_t(0), js.cols.size(), [&](size_t j) {
          const std::vector<uint32_t>& us = pb.texel_meas(js.cols[j].texel);
          keep[j] = fits_better(pb, model, us.data(), us.size(),
                                [&](size_t, uint32_t u) { return mt.pixels.data() + 3 * size_t(u); });
        });
        trial = cur;
        for (size_t j = 0; j < js.cols.size(); ++j)
          if (keep[j]) trial[js.cols[j].texel] = step[js.cols[j].texel];
        mt = pb.model_of(trial);
        if (round == 0) step = trial;
      }
      const double Jt = pb.tone_objective(mt), Ct = pb.check_objective(mt);
      if (Jt < J && Ct <= C) {
        C = Ct;
        kept = true;
        Jn = Jt;
        cur = std::move(trial);
        model = std::move(mt);
        lambda = std::max(lambda / 3, 1e-6);
      } else {
        lambda *= 8;
      }
    }
    sum.accepted.push_back(kept);
    sum.objective.push_back(Jn);
    if (progress)
      std::fprintf(stderr,
                   "refine: joint %d: objective %.6g, check views %.6g, %zu unknowns, %.3g M Jacobian entries, %d CG "
                   "iterations, %d tries, lambda %.2g, %.1f s (%.1f s in all)\n",
                   it, Jn, pb.check_objective(model), js.unknowns, 1e-6 * double(js.entries), cg, tries, lambda,
                   seconds_since(ti), seconds_since(t0));
    const double gain = (J - Jn) / J;
    J = Jn;
    if (!kept) {
      sum.stopped = "joint step refused (no damping of it lowered the objective without raising the check views' part)";
      break;
    }
    sum.stopped = "iterations";
    if (gain < 1e-4) {
      sum.stopped = "converged (objective fell by less than 1e-4 relative in a joint step)";
      break;
    }
  }
  pb.model_reads(model);  // the reads of the final maps (the sweeps used the pixels directly)
  sum.texels = size_t(std::count_if(by_texel.begin(), by_texel.end(), [](const auto& v) { return !v.empty(); }));
  sum.samples = pb.samples().size();
  sum.pixels = pb.pixels();
  sum.points = pb.points();
  sum.seconds = seconds_since(t0);
  out.params = std::move(cur);
  out.model = std::move(model);
  return out;
}
}  // namespace

RefineSummary refine_fit(const std::string& capture_dir, const std::string& samples_path, const std::string& base_fit_dir,
                         const std::string& out_dir, const fit::FitSettings& settings, const RefineOptions& o) {
  const auto t0 = std::chrono::steady_clock::now();
  settings.validate("refine settings");
  if (!settings.refine.enabled) throw Error("refine settings", "refine is not enabled");
  const fit::SurfaceFit base = fit::read_surface_fit(base_fit_dir);
  const std::string base_json = (fs::path(base_fit_dir) / "fit.json").string();
  if (base.info.at("settings") != fit::without_refine(settings).to_json())
    throw Error(base_json, "was fitted with other settings than the refinement starts from (its settings must be the "
                           "refinement's without refine)");
  const fs::path out(out_dir);
  if (fs::weakly_canonical(out) == fs::weakly_canonical(fs::path(base_fit_dir)))
    throw Error(out_dir, "is the fit being refined: write the refinement to another folder");
  const Problem pb(capture_dir, samples_path, base, settings.refine.quadrature, settings.refine.check_views, o.progress);
  if (fit::fit_config_hash(base.info.at("settings"), pb.samples_file().content_hash) != base.info.value("config_hash", ""))
    throw Error(base_json, "is not a fit of " + samples_path + " (its config_hash differs)");
  // A study's start: another fit's parameters on the same texels, where the models agree.
  fit::FitSettings written = settings;
  fit::SurfaceFit start = base;
  size_t started = 0;
  if (!o.start_from.empty()) {
    const fit::SurfaceFit other = fit::read_surface_fit(o.start_from);
    if (other.texels.size() != base.texels.size())
      throw Error(o.start_from, "has " + std::to_string(other.texels.size()) + " texels but the fit being refined " +
                                    std::to_string(base.texels.size()) + ": a start must be a fit of the same texels");
    for (size_t i = 0; i < base.texels.size(); ++i) {
      const fit::TexelFit &a = base.texels[i], &b = other.texels[i];
      if (a.id != b.id)
        throw Error(o.start_from, "row " + std::to_string(i + 1) + " is texel " + std::to_string(b.id) + " but the fit being refined has " +
                                      std::to_string(a.id) + " there: a start must be a fit of the same texels");
      if (pb.valid(i) && fit::has_fit(b.status) && a.lobes == b.lobes && a.normals == b.normals) {
        start.texels[i].params = b.params;
        ++started;
      }
    }
    if (started == 0) throw Error(o.start_from, "has no fitted texel of the refined fit's model to start from");
    written.refine.start_from = other.info.value("config_hash", "");
    if (!settings.refine.start_from.empty() && settings.refine.start_from != written.refine.start_from)
      throw Error(o.start_from, "is the fit " + written.refine.start_from + " but the settings name the start " +
                                    settings.refine.start_from);
    if (o.progress) std::fprintf(stderr, "refine: %zu texels start from %s\n", started, o.start_from.c_str());
  } else if (!settings.refine.start_from.empty()) {
    throw Error("refine settings", "name a start fit (refine.start_from " + settings.refine.start_from +
                                       ") but no folder was given to start from");
  }
  Refinement r = run_refinement(pb, start, settings, o.progress);

  // The refined fit: the base's rows with the new parameters, each texel's objective and RMS
  // those of its samples against the model's reads.
  std::vector<double> texel_sum(base.texels.size(), 0.0);
  std::vector<size_t> texel_n(base.texels.size(), 0);
  for (size_t k = 0; k < pb.samples().size(); ++k) {
    const ReadSample& rs = pb.samples()[k];
    for (int c = 0; c < 3; ++c) {
      const double d = (rs.measured[c] - r.model.reads[3 * k + size_t(c)]) * rs.weight_radiance;
      texel_sum[rs.texel] += d * d;
    }
    ++texel_n[rs.texel];
  }
  std::string csv = fit::csv_header(base.model) + "\n";
  for (size_t i = 0; i < base.texels.size(); ++i) {
    fit::TexelFit t = base.texels[i];
    if (pb.valid(i) && texel_n[i] > 0) {
      t.params = r.params[i];
      t.objective = texel_sum[i];
      t.rms = std::sqrt(texel_sum[i] / double(3 * texel_n[i]));  // radiance, W m^-2 sr^-1
    }
    csv += fit::csv_row(t, base.model) + "\n";
  }
  const FolderLock lock(out, false, "cider refine");
  if (fs::exists(out / "fit.json")) {
    if (!o.force) throw Error((out / "fit.json").string(), "already holds a fit; pass --force to replace it");
    remove_owned_files(out, fit::is_fit_file, "a fit");
  } else if (fs::exists(out) && !fs::is_empty(out)) {
    remove_owned_files(out, fit::is_fit_file, "a fit");  // refuses, listing them, when it holds other files
  }
  fs::create_directories(out);
  json m = base.info;
  m["software"] = software_json();
  m["settings"] = written.to_json();
  m["config_hash"] = fit::fit_config_hash(m["settings"], pb.samples_file().content_hash);
  m["status"] = "running";
  m.erase("files");
  write_file_atomic((out / "fit.json").string(), m.dump(2) + "\n");
  FileLedger files;
  files.add("texels.csv", write_file_atomic((out / "texels.csv").string(), csv));
  const std::string history = fs::exists(fs::path(base_fit_dir) / "history.csv")
                                  ? read_file((fs::path(base_fit_dir) / "history.csv").string())
                                  : std::string("texel_id,evaluations,best_objective\n");
  files.add("history.csv", write_file_atomic((out / "history.csv").string(), history));
  const RefineSummary& sum = r.summary;
  json accepted = json::array();
  for (bool a : sum.accepted) accepted.push_back(a);
  m["refine"] = {{"from", base_fit_dir},
                 {"start_from", o.start_from.empty() ? json(nullptr) : json{{"fit", o.start_from}, {"texels", started}}},
                 {"objective", sum.objective},
                 {"accepted", accepted},
                 {"stopped", sum.stopped},
                 {"texels", sum.texels},
                 {"samples", sum.samples},
                 {"pixels", sum.pixels},
                 {"points", sum.points},
                 {"seconds", sum.seconds},
                 {"objective_definition",
                  "sum over the (capture, pixel) pairs the samples read and channels of (tone(pixel) - "
                  "tone(model pixel))^2, radiance, tone the evaluation's convention at white level 0.5 "
                  "(docs/evaluation.md)"}};
  m["timings_s"] = {{"total", seconds_since(t0)}, {"tiles_from", base_fit_dir}, {"tiles_from_s", base.wall_seconds()}};
  m["files"] = files.to_json();
  m["status"] = "complete";
  write_file_atomic((out / "fit.json").string(), m.dump(2) + "\n");
  RefineSummary result = sum;
  result.seconds = seconds_since(t0);
  return result;
}


RefineObjective refine_objective(const std::string& capture_dir, const std::string& samples_path, const std::string& fit_dir,
                                 int quadrature, int check_views) {
  const fit::SurfaceFit f = fit::read_surface_fit(fit_dir);
  const Problem pb(capture_dir, samples_path, f, quadrature, check_views, false);
  const Model m = pb.model_of(params_of(f));
  return {pb.tone_objective(m), pb.check_objective(m)};
}

std::vector<SampleRead> sample_reads(const std::string& capture_dir, const std::string& samples_path,
                                     const std::string& fit_dir, int quadrature) {
  const fit::SurfaceFit f = fit::read_surface_fit(fit_dir);
  const Problem pb(capture_dir, samples_path, f, quadrature, 0, false);
  const std::vector<double> reads = pb.reads(params_of(f)).reads;
  std::vector<SampleRead> out(pb.samples().size());
  for (size_t k = 0; k < out.size(); ++k) {
    const ReadSample& rs = pb.samples()[k];
    out[k].texel = rs.texel;
    out[k].capture = rs.capture;
    for (int c = 0; c < 3; ++c) {
      out[k].measured[c] = rs.measured[c];
      out[k].model[c] = reads[3 * k + size_t(c)];
    }
  }
  return out;
}

std::vector<BlockJacobianCheck> check_block_jacobians(const std::string& capture_dir, const std::string& samples_path,
                                                      const std::string& fit_dir, const fit::FitSettings& settings,
                                                      size_t texels) {
  const fit::SurfaceFit f = fit::read_surface_fit(fit_dir);
  const Problem pb(capture_dir, samples_path, f, settings.refine.quadrature, settings.refine.check_views, false);
  const std::vector<fit::Params> params = params_of(f);
  const Problem::Shaded sd = pb.shade(params);
  const HeldMaps held(pb, params);
  std::vector<std::vector<uint32_t>> by_texel(f.texels.size());
  for (size_t k = 0; k < pb.samples().size(); ++k) by_texel[pb.samples()[k].texel].push_back(uint32_t(k));
  std::vector<BlockJacobianCheck> out;
  for (uint32_t t = 0; t < f.texels.size() && out.size() < texels; ++t) {
    if (!pb.valid(t) || by_texel[t].empty()) continue;
    const PixelBlock block(pb, held, t, f.texels[t], params[t], sd, settings, by_texel[t]);
    if (block.rows == 0) continue;
    const int dim = block.m.dim(), dim_brdf = block.brdf_model.dim();
    std::vector<double> r(block.rows), J(block.rows * size_t(dim)), rp(block.rows), rm(block.rows), x(block.x0);
    block.jacobian(x.data(), r.data(), J.data());
    BlockJacobianCheck c;
    c.texel = t;
    for (int d = 0; d < dim_brdf; ++d) {
      if (block.held_dim(d)) continue;
      ++c.free_columns;
      const double h = 1e-6 * std::max(1.0, std::abs(x[size_t(d)]));
      std::vector<double> xp = x, xm = x;
      xp[size_t(d)] = std::min(x[size_t(d)] + h, block.box.hi[size_t(d)]);
      xm[size_t(d)] = std::max(x[size_t(d)] - h, block.box.lo[size_t(d)]);
      block.residuals(xp.data(), rp.data());
      block.residuals(xm.data(), rm.data());
      for (size_t i = 0; i < block.rows; ++i) {
        const double numeric = (rp[i] - rm[i]) / (xp[size_t(d)] - xm[size_t(d)]);
        c.max_error = std::max(c.max_error, std::abs(J[size_t(d) * block.rows + i] - numeric));
        c.max_entry = std::max(c.max_entry, std::abs(numeric));
      }
    }
    out.push_back(c);
  }
  return out;
}

JointJacobianCheck check_joint_jacobian(const std::string& capture_dir, const std::string& samples_path,
                                        const std::string& fit_dir, const fit::FitSettings& settings) {
  const fit::SurfaceFit f = fit::read_surface_fit(fit_dir);
  const Problem pb(capture_dir, samples_path, f, settings.refine.quadrature, settings.refine.check_views, false);
  const std::vector<fit::Params> params = params_of(f);
  std::vector<std::vector<uint32_t>> by_texel(f.texels.size());
  for (size_t k = 0; k < pb.samples().size(); ++k) by_texel[pb.samples()[k].texel].push_back(uint32_t(k));
  const Model model = pb.model_of(params);
  const JointSystem js(pb, f.texels, params, pb.shade(params), model, settings, by_texel);
  // A direction of unit-scale steps in the free dims that stay inside the box either way.
  const double h = 1e-6;
  Rng rng(7);
  std::vector<double> v(js.unknowns, 0.0);
  for (const auto& c : js.cols)
    for (int d = 0; d < c.dim; ++d) {
      const double scale = std::max(1.0, std::abs(c.x0[size_t(d)])), step = (2 * rng.uniform() - 1) * scale;
      const bool inside = c.x0[size_t(d)] - 2 * h * scale > c.lo[size_t(d)] && c.x0[size_t(d)] + 2 * h * scale < c.hi[size_t(d)];
      if (c.JtJ(d, d) > 0 && inside) v[c.first + size_t(d)] = step;
    }
  std::vector<double> Jv(model.pixels.size()), rp, rm, hv(v.size());
  js.apply(v, Jv);
  std::vector<fit::Params> plus = params, minus = params;
  for (size_t i = 0; i < v.size(); ++i) hv[i] = h * v[i];
  js.step(hv, plus);
  for (double& x : hv) x = -x;
  js.step(hv, minus);
  pb.training_residuals(pb.model_of(plus), rp);
  pb.training_residuals(pb.model_of(minus), rm);
  JointJacobianCheck out;
  out.unknowns = js.unknowns;
  double diff = 0, norm = 0;
  for (size_t i = 0; i < rp.size(); ++i) {
    if (rp[i] == 0 && rm[i] == 0 && Jv[i] == 0) continue;
    const double numeric = (rp[i] - rm[i]) / (2 * h);
    diff += (Jv[i] - numeric) * (Jv[i] - numeric);
    norm += numeric * numeric;
    ++out.rows;
  }
  out.relative_error = std::sqrt(diff / norm);
  // The transpose: <y, J v> against <J^T y, v>, y random on the rows J fills.
  std::vector<double> y(Jv.size(), 0.0), Jty(v.size());
  for (size_t i = 0; i < y.size(); ++i)
    if (Jv[i] != 0) y[i] = 2 * rng.uniform() - 1;
  js.apply_transpose(y, Jty);
  double a = 0, b = 0;
  for (size_t i = 0; i < y.size(); ++i) a += y[i] * Jv[i];
  for (size_t i = 0; i < v.size(); ++i) b += Jty[i] * v[i];
  out.adjoint_error = std::abs(a - b) / std::max(std::abs(a), std::abs(b));
  return out;
}

}  // namespace cider::eval
