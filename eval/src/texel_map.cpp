#define GLM_ENABLE_EXPERIMENTAL
#include "cider/eval/texel_map.h"

#include <glm/gtx/quaternion.hpp>

#include <algorithm>
#include <cmath>
#include <limits>

#include "cider/error.h"
#include "cider/rng.h"

namespace cider::eval {
namespace {

Vec3 vec(const float v[3]) { return {v[0], v[1], v[2]}; }

}  // namespace

namespace {
std::vector<Vec3> header_normals(const fit::SamplesFile& f, const char* key) {
  std::vector<Vec3> out(f.texels.size());
  const auto it = f.header.find(key);
  if (it != f.header.end()) {
    if (!it->is_array() || it->size() != f.texels.size())
      throw Error("samples header", std::string(key) + " must hold one normal per texel");
    for (size_t i = 0; i < out.size(); ++i)
      out[i] = glm::normalize(Vec3((*it)[i][0].get<double>(), (*it)[i][1].get<double>(), (*it)[i][2].get<double>()));
  } else {
    for (size_t i = 0; i < out.size(); ++i) out[i] = glm::normalize(vec(f.texels[i].normal));
  }
  return out;
}
}  // namespace

std::vector<Vec3> true_normals(const fit::SamplesFile& f) { return header_normals(f, "true_normals"); }
std::vector<Vec3> mesh_normals(const fit::SamplesFile& f) { return header_normals(f, "mesh_normals"); }

Frame texel_frame(const fit::TexelRecord& r) {
  return Frame::from_normal_tangent(glm::normalize(vec(r.normal)), vec(r.tangent));
}

Vec3 fitted_normal(const fit::TexelRecord& r, const fit::Params& p) {
  const auto n = p.normal_local();  // the fitter's offset (docs/fitting.md)
  return glm::normalize(texel_frame(r).to_world({n[0], n[1], n[2]}));
}

glm::dmat3 normal_rotation(const Vec3& mesh_normal, const Vec3& normal) {
  return glm::mat3_cast(glm::rotation(mesh_normal, normal));
}

std::vector<TexelShading> fitted_shading(const fit::SamplesFile& f, const fit::SurfaceFit& fit) {
  if (fit.texels.size() != f.texels.size())
    throw Error("fit", "holds " + std::to_string(fit.texels.size()) + " texels but the samples file " +
                           std::to_string(f.texels.size()));
  std::vector<Vec3> mesh = mesh_normals(f);
  std::vector<TexelShading> out(f.texels.size());
  for (size_t i = 0; i < out.size(); ++i) {
    const fit::TexelFit& t = fit.texels[i];
    if (!fit::has_fit(t.status)) continue;
    out[i].valid = true;
    out[i].brdf = t.params.reflectance();  // the BRDF part of the fitted parameters
    Vec3 used = fitted_normal(f.texels[i], t.params);
    // The minimal rotation from the mesh normal to the used one (identity when they agree).
    out[i].rotation = normal_rotation(mesh[i], used);
  }
  return out;
}

std::vector<TexelShading> truth_shading(const fit::SamplesFile& f, const Scene& scene, const std::vector<bool>& valid) {
  std::vector<TexelShading> out(f.texels.size());
  for (size_t i = 0; i < out.size(); ++i) {
    const fit::TexelRecord& r = f.texels[i];
    if (r.surface_id < 0 || size_t(r.surface_id) >= scene.meshes().size())
      throw Error("samples file", "texel " + std::to_string(r.id) + " names surface " + std::to_string(r.surface_id) +
                                      ", which the capture's scene does not have");
    out[i].valid = i < valid.size() && valid[i];
    out[i].scene_frame = true;
    const Mesh& m = scene.meshes()[size_t(r.surface_id)];
    out[i].brdf = scene.materials()[size_t(m.material)].at(Vec2(r.uv[0], r.uv[1]));
  }
  return out;
}

TexelFilter parse_texel_filter(const std::string& name, const std::string& source) {
  if (name == "nearest") return TexelFilter::Nearest;
  if (name == "bilinear") return TexelFilter::Bilinear;
  throw Error(source, "unknown texel filter \"" + name + "\" (expected nearest or bilinear)");
}
const char* to_string(TexelFilter f) { return f == TexelFilter::Nearest ? "nearest" : "bilinear"; }

uint64_t TexelMap::key(int surface, long ix, long iy, long iz) const {
  return hash_ids({uint64_t(surface), uint64_t(ix), uint64_t(iy), uint64_t(iz)});
}

TexelMap::TexelMap(const fit::SamplesFile& f, std::vector<TexelShading> shading, TexelFilter filter)
    : shading_(std::move(shading)), filter_(filter) {
  if (shading_.size() != f.texels.size()) throw Error("TexelMap", "one shading entry per texel expected");
  quat_.reserve(shading_.size());
  for (const TexelShading& t : shading_) quat_.push_back(glm::quat_cast(t.rotation));
  if (f.header.contains("texels") && f.header["texels"].is_object())
    atlas_ = f.header["texels"].value("atlas_resolution", 0);
  if (filter_ == TexelFilter::Bilinear && atlas_ > 0) {
    // Atlas texels sit at uv ((i + 0.5) / R, (j + 0.5) / R); surface patches do not.
    for (size_t i = 0; i < f.texels.size(); ++i) {
      const double x = f.texels[i].uv[0] * atlas_ - 0.5, y = f.texels[i].uv[1] * atlas_ - 0.5;
      const long ix = std::lround(x), iy = std::lround(y);
      if (std::abs(x - double(ix)) > 1e-3 || std::abs(y - double(iy)) > 1e-3) continue;
      atlas_cell_.emplace(key(f.texels[i].surface_id, ix, iy, 0), uint32_t(i));
      atlas_surfaces_.insert(f.texels[i].surface_id);
    }
  }
  sites_.reserve(f.texels.size());
  for (const auto& r : f.texels) sites_.push_back({vec(r.position), glm::normalize(vec(r.normal)), r.surface_id});
  // Cell size from the texel spacing: the 90th percentile of the nearest-neighbour distance
  // of a deterministic subset. Spacing varies (UV atlases crowd texels where the mapping
  // shrinks, e.g. at a sphere's poles), and the search reaches kMaxRing cells: sized by the
  // median, the sparse regions would have points with no texel in reach.
  const size_t n = sites_.size();
  if (n >= 2) {
    std::vector<double> nn;
    const size_t step = std::max<size_t>(1, n / 256);
    for (size_t i = 0; i < n; i += step) {
      double best = std::numeric_limits<double>::infinity();
      for (size_t j = 0; j < n; ++j)
        if (j != i) {
          Vec3 d = sites_[j].p - sites_[i].p;
          double d2 = glm::dot(d, d);
          if (d2 > 0) best = std::min(best, d2);
        }
      if (std::isfinite(best)) nn.push_back(std::sqrt(best));
    }
    if (!nn.empty()) {
      std::sort(nn.begin(), nn.end());
      cell_ = nn[std::min(nn.size() - 1, nn.size() * 9 / 10)];
    }
  }
  for (size_t i = 0; i < n; ++i) {
    const Vec3& p = sites_[i].p;
    grid_[key(sites_[i].surface, long(std::floor(p.x / cell_)), long(std::floor(p.y / cell_)),
              long(std::floor(p.z / cell_)))]
        .push_back(uint32_t(i));
  }
}

long TexelMap::lookup(int surface_id, const Vec3& p, const Vec3& n) const {
  const long cx = long(std::floor(p.x / cell_)), cy = long(std::floor(p.y / cell_)), cz = long(std::floor(p.z / cell_));
  long best = -1;
  double best_d2 = std::numeric_limits<double>::infinity();
  constexpr int kMaxRing = 4;
  for (int r = 0; r <= kMaxRing; ++r) {
    // The shell of cells at Chebyshev distance r from the point's cell.
    for (long dz = -r; dz <= r; ++dz)
      for (long dy = -r; dy <= r; ++dy)
        for (long dx = -r; dx <= r; ++dx) {
          if (std::max({std::abs(dx), std::abs(dy), std::abs(dz)}) != r) continue;
          auto it = grid_.find(key(surface_id, cx + dx, cy + dy, cz + dz));
          if (it == grid_.end()) continue;
          for (uint32_t i : it->second) {
            const Site& s = sites_[i];
            if (glm::dot(s.n, n) <= 0.2) continue;
            Vec3 d = s.p - p;
            double d2 = glm::dot(d, d);
            if (d2 < best_d2 || (d2 == best_d2 && long(i) < best)) {
              best_d2 = d2;
              best = long(i);
            }
          }
        }
    // Every site outside the searched cube is farther than r cells.
    if (best >= 0 && best_d2 <= double(r) * r * cell_ * cell_) return best;
  }
  return best;
}

long TexelMap::lookup_either_side(int surface_id, const Vec3& p, const Vec3& n) const {
  const long i = lookup(surface_id, p, n);
  return i >= 0 ? i : lookup(surface_id, p, -n);
}

bool TexelMap::gather_atlas(int surface_id, const Vec2& uv, const Vec3& p, const Vec3& normal, TexelWeights& out) const {
  out = {};
  if (atlas_cell_.empty()) return false;
  // Neighbours in uv must be neighbours on the surface: an atlas packs charts side by side, and
  // a texel across a chart border (far in 3D) or on the other face of a thin shell stays out.
  const double reach2 = 9.0 * cell_ * cell_;
  const double x = uv.x * atlas_ - 0.5, y = uv.y * atlas_ - 0.5;
  const long i0 = long(std::floor(x)), j0 = long(std::floor(y));
  const double fx = x - double(i0), fy = y - double(j0);
  for (int c = 0; c < 4; ++c) {
    const int dx = c & 1, dy = c >> 1;
    auto it = atlas_cell_.find(key(surface_id, i0 + dx, j0 + dy, 0));
    if (it == atlas_cell_.end() || !shading_[it->second].valid) continue;
    const Site& site = sites_[it->second];
    const Vec3 d = site.p - p;
    if (glm::dot(d, d) > reach2 || std::abs(glm::dot(site.n, normal)) <= 0.2) continue;
    const double wc = (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy);
    if (!(wc > 0)) continue;
    out.idx[out.n] = it->second;
    out.w[out.n++] = wc;
  }
  return out.n > 0;
}

bool TexelMap::blend(int surface_id, const Vec2& uv, const Vec3& p, const Vec3& normal, Reflectance& brdf,
                     glm::dmat3& rotation, bool& scene_frame) const {
  TexelWeights t;
  gather_atlas(surface_id, uv, p, normal, t);
  return mix(t.idx, t.w, t.n, brdf, rotation, scene_frame);
}

bool TexelMap::gather_patch(int surface_id, const Vec3& p, const Vec3& normal, TexelWeights& out) const {
  // The patch's neighbours: every valid texel of the surface within one texel spacing h of the
  // point (normal not perpendicular), weighted (1 - d / h)^2, which is 1 at a texel's own site
  // with its neighbours at 0 there, and falls to 0 as a texel leaves reach (continuous); the
  // four largest weights are kept.
  out = {};
  const double h = cell_;
  const long cx = long(std::floor(p.x / cell_)), cy = long(std::floor(p.y / cell_)), cz = long(std::floor(p.z / cell_));
  uint32_t* idx = out.idx;
  double* w = out.w;
  int& n = out.n;
  for (long dz = -1; dz <= 1; ++dz)
    for (long dy = -1; dy <= 1; ++dy)
      for (long dx = -1; dx <= 1; ++dx) {
        auto it = grid_.find(key(surface_id, cx + dx, cy + dy, cz + dz));
        if (it == grid_.end()) continue;
        for (uint32_t i : it->second) {
          const Site& s = sites_[i];
          if (!shading_[i].valid || std::abs(glm::dot(s.n, normal)) <= 0.2) continue;
          const double d = glm::length(s.p - p);
          if (!(d < h)) continue;
          const double wi = (1 - d / h) * (1 - d / h);
          // Keep the four largest (ties by index, so the result does not depend on grid order).
          const bool full = n == 4;
          if (full && (wi < w[3] || (wi == w[3] && i > idx[3]))) continue;
          int at = full ? 3 : n++;
          idx[at] = i;
          w[at] = wi;
          while (at > 0 && (w[at] > w[at - 1] || (w[at] == w[at - 1] && idx[at] < idx[at - 1]))) {
            std::swap(w[at], w[at - 1]);
            std::swap(idx[at], idx[at - 1]);
            --at;
          }
        }
      }
  return n > 0;
}

bool TexelMap::patch_blend(int surface_id, const Vec3& p, const Vec3& normal, Reflectance& brdf, glm::dmat3& rotation,
                           bool& scene_frame) const {
  TexelWeights t;
  gather_patch(surface_id, p, normal, t);
  return mix(t.idx, t.w, t.n, brdf, rotation, scene_frame);
}

bool TexelMap::mixable(const uint32_t* idx, const double* w, int n) const {
  double total = 0;
  for (int k = 0; k < n; ++k) total += w[k];
  if (n == 0 || !(total > 0)) return false;
  const TexelShading& first = shading_[idx[0]];
  for (int k = 0; k < n; ++k)
    if (shading_[idx[k]].scene_frame != first.scene_frame || shading_[idx[k]].brdf.family != Family::Lafortune)
      return false;  // only Lafortune BRDFs blend into one of their family
  if (all_same(idx, n)) return true;
  int lobes = 0;
  for (int k = 0; k < n; ++k) lobes += shading_[idx[k]].brdf.lafortune.lobe_count;
  return lobes <= Lafortune::kMaxLobes;
}

bool TexelMap::all_same(const uint32_t* idx, int n) const {
  // Texels that agree give exactly their own values (a constant material stays bit-exact).
  auto same = [&](const TexelShading& a, const TexelShading& b) {
    const Lafortune &la = a.brdf.lafortune, &lb = b.brdf.lafortune;
    if (la.rho_d != lb.rho_d || la.lobe_count != lb.lobe_count || a.rotation != b.rotation) return false;
    for (int l = 0; l < la.lobe_count; ++l) {
      const LafortuneLobe &p = la.lobes[l], &r = lb.lobes[l];
      if (p.cx != r.cx || p.cy != r.cy || p.cz != r.cz || p.n != r.n) return false;
    }
    return true;
  };
  for (int k = 1; k < n; ++k)
    if (!same(shading_[idx[0]], shading_[idx[k]])) return false;
  return true;
}

TexelWeights TexelMap::weights(const SurfacePoint& sp) const {
  // Every test sees the mesh frame only (never the scene's normal map): a fit's forward model
  // (refine.h) uses these weights.
  const Vec3& n = sp.mesh_frame.n;
  TexelWeights t;
  if (filter_ == TexelFilter::Bilinear) {
    if (gather_atlas(sp.surface_id, sp.uv, sp.p, n, t) && mixable(t.idx, t.w, t.n)) return t;
    if (!atlas_surfaces_.count(sp.surface_id) && gather_patch(sp.surface_id, sp.p, n, t) && mixable(t.idx, t.w, t.n))
      return t;
  }
  t = {};
  const long i = lookup_either_side(sp.surface_id, sp.p, n);
  if (i >= 0 && shading_[size_t(i)].valid) {
    t.n = 1;
    t.idx[0] = uint32_t(i);
    t.w[0] = 1;
    t.nearest = true;
  }
  return t;
}

bool TexelMap::mix(const uint32_t* idx, const double* w, int n, Reflectance& out, glm::dmat3& rotation,
                    bool& scene_frame) const {
  if (!mixable(idx, w, n)) return false;
  double total = 0;
  for (int k = 0; k < n; ++k) total += w[k];
  const TexelShading& first = shading_[idx[0]];
  if (all_same(idx, n)) {
    out = first.brdf;
    rotation = first.rotation;
    scene_frame = first.scene_frame;
    return true;
  }
  // The blend of the BRDF values: sum_k w_k f_k is rho = sum w_k rho_k plus every texel's
  // lobes, each scaled by its weight as w max(0, C.x)^n = max(0, w^(1/n) C.x)^n: a Lafortune
  // BRDF again, whatever the lobes' order or count (blending parameters would pair unrelated
  // lobes of different texels).
  out = Reflectance::of(Lafortune{});
  Lafortune& brdf = out.lafortune;
  for (int k = 0; k < n; ++k) {
    const TexelShading& t = shading_[idx[k]];
    const Lafortune& tb = t.brdf.lafortune;
    const double wk = w[k] / total;
    brdf.rho_d += wk * tb.rho_d;
    for (int l = 0; l < tb.lobe_count; ++l) {
      const LafortuneLobe& src = tb.lobes[l];
      const double scale = std::exp(std::log(wk) / src.n);
      brdf.lobes[brdf.lobe_count++] = {scale * src.cx, scale * src.cy, scale * src.cz, src.n};
    }
  }
  rotation = blended_rotation(idx, w, n);
  scene_frame = first.scene_frame;
  return true;
}

glm::dmat3 TexelMap::blended_rotation(const uint32_t* idx, const double* w, int n) const {
  return blend_rotations(w, n, [&](int k) -> const glm::dquat& { return quat_[idx[k]]; });
}

void TexelMap::shade(const SurfacePoint& sp, Reflectance& brdf, Frame& shading) const {
  const TexelWeights t = weights(sp);
  glm::dmat3 rotation(1.0);
  bool scene_frame = false;
  if (t.n == 0) {
    brdf = Reflectance::of(Lafortune{});  // black: such pixels are not scored
    return;
  }
  if (t.nearest) {
    const TexelShading& ts = shading_[t.idx[0]];
    brdf = ts.brdf;
    rotation = ts.rotation;
    scene_frame = ts.scene_frame;
  } else {
    mix(t.idx, t.w, t.n, brdf, rotation, scene_frame);
  }
  if (scene_frame) return;
  shading.t = rotation * sp.mesh_frame.t;
  shading.b = rotation * sp.mesh_frame.b;
  shading.n = rotation * sp.mesh_frame.n;
}

}  // namespace cider::eval
