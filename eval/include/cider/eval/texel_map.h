#pragma once
// Texel maps as a material: the evaluation stage re-renders the rig with the fitted (or the
// true) reflectance of every texel, through the same integrator as the capture.
//
// Lookup (TexelFilter): `nearest`, a surface point takes the reflectance of the nearest texel
// (in 3D) of its own surface whose normal faces the same way (n . n_texel > 0.2): the texel's
// cell on the surface, independent of UV seams and usable for surface patches alike.
// `bilinear` (atlas texels), the point blends the four texels around its uv on the atlas
// grid with bilinear weights, over those that exist, are valid and lie near the point on the
// surface (within 3 texel spacings, normal not perpendicular: no blending across charts): the BRDF values (rho_d
// linearly, and every texel's lobes with C scaled by w^(1/n), which is w times the lobe: a
// Lafortune BRDF with up to 8 lobes) and the texels' normal rotations as a normalised
// quaternion sum; texels of another family (microfacet) do not blend into one BRDF of theirs
// and are looked up nearest. Surface patches (no atlas grid) blend the same way over the texels
// within one texel spacing of the point, weighted (1 - d / spacing)^2; a point with no texel
// in reach takes the nearest texel.
// Facing tests (a texel's normal not perpendicular to the point's) use the point's mesh
// normal, so the lookup sees only what a fit sees.
// Frame: the point's own interpolated mesh frame (SurfacePoint::mesh_frame, without the
// scene's normal map), turned by the texel's rotation (from the texel's mesh normal to the
// normal the pipeline ended with: the resampler's, possibly perturbed, normal corrected by
// the fitted normal offset). A map with no normal change therefore shades with the mesh's
// smooth normals, not with faceted per-texel ones. The truth map keeps the scene's own
// shading frame (normal map included).
#include <cstdint>
#include <glm/glm.hpp>
#include <glm/gtc/quaternion.hpp>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "cider/fit/samples_file.h"
#include "cider/fit/surface.h"
#include "cider/integrator.h"
#include "cider/reflectance.h"
#include "cider/scene.h"

namespace cider::eval {

struct TexelShading {
  bool valid = false;        // no fit here: renders black and is not scored
  Reflectance brdf;
  glm::dmat3 rotation{1.0};  // world rotation applied to the point's mesh frame
  bool scene_frame = false;  // keep the scene's shading frame instead (the truth map)
};

// The texels that shade a point and their weights (not normalised), as TexelMap::shade
// combines them: a blend of n <= 4 texels, or with `nearest` the one texel looked up
// nearest; n = 0: no valid texel (black).
struct TexelWeights {
  int n = 0;
  uint32_t idx[4] = {0, 0, 0, 0};
  double w[4] = {0, 0, 0, 0};
  bool nearest = false;
};

enum class TexelFilter { Nearest, Bilinear };
TexelFilter parse_texel_filter(const std::string& name, const std::string& source);
const char* to_string(TexelFilter f);

class TexelMap final : public ReflectanceOverride {
 public:
  // Texel positions, normals and surfaces come from the samples file's texel records; the
  // atlas grid (for bilinear lookup) from its header's texels.atlas_resolution.
  TexelMap(const fit::SamplesFile& f, std::vector<TexelShading> shading, TexelFilter filter = TexelFilter::Nearest);

  // Index of the texel that shades (surface, p, n), or -1 when none is within a few cells.
  long lookup(int surface_id, const Vec3& p, const Vec3& n) const;
  // The same for a point whose normal may face either way (a hit's shading normal faces
  // the ray; texels face out): the texel on the side of n, else on the other side.
  long lookup_either_side(int surface_id, const Vec3& p, const Vec3& n) const;
  void shade(const SurfacePoint& sp, Reflectance& brdf, Frame& shading) const override;
  // The texels whose values shade sp and their weights: the bilinear (or patch) blend where it
  // applies, else the nearest texel. Every facing test uses the point's mesh frame, never the
  // scene's normal map.
  TexelWeights weights(const SurfacePoint& sp) const;
  // The bilinear blend at (surface, uv) of a point p with shading normal n; false where it does
  // not apply (no valid atlas texel among the four within 3 texel spacings of p whose normal
  // is not perpendicular to n, or more lobes than a BRDF holds).
  bool blend(int surface_id, const Vec2& uv, const Vec3& p, const Vec3& n, Reflectance& brdf, glm::dmat3& rotation,
             bool& scene_frame) const;
  // For texels without an atlas grid (surface patches): the blend of the texels within one
  // texel spacing of p, weighted (1 - d / spacing)^2 (at most four); false when none is in reach.
  bool patch_blend(int surface_id, const Vec3& p, const Vec3& n, Reflectance& brdf, glm::dmat3& rotation,
                   bool& scene_frame) const;
  const std::vector<TexelShading>& texels() const { return shading_; }
  double cell_size() const { return cell_; }

 private:
  struct Site {
    Vec3 p, n;
    int surface;
  };
  uint64_t key(int surface, long ix, long iy, long iz) const;
  bool gather_atlas(int surface_id, const Vec2& uv, const Vec3& p, const Vec3& normal, TexelWeights& out) const;
  bool gather_patch(int surface_id, const Vec3& p, const Vec3& normal, TexelWeights& out) const;
  // Whether texels idx[0..n) blend into one BRDF (Lafortune, one frame rule, <= kMaxLobes
  // lobes unless all agree), and whether they all agree.
  bool mixable(const uint32_t* idx, const double* w, int n) const;
  bool all_same(const uint32_t* idx, int n) const;
  // The rotation a blend of texels idx[0..n) with weights w applies to the mesh frame: the
  // normalised weighted sum of their rotations' quaternions.
  glm::dmat3 blended_rotation(const uint32_t* idx, const double* w, int n) const;
  // The value blend of texels idx[0..n) with weights w (normalised here).
  bool mix(const uint32_t* idx, const double* w, int n, Reflectance& brdf, glm::dmat3& rotation, bool& scene_frame) const;
  std::vector<Site> sites_;
  std::vector<TexelShading> shading_;
  std::unordered_map<uint64_t, std::vector<uint32_t>> grid_;
  double cell_ = 1e-3;
  TexelFilter filter_ = TexelFilter::Nearest;
  int atlas_ = 0;                                    // texels per UV unit (0: no atlas)
  std::unordered_map<uint64_t, uint32_t> atlas_cell_;  // (surface, i, j) -> texel
  std::unordered_set<int> atlas_surfaces_;             // surfaces with atlas texels
  std::vector<glm::dquat> quat_;                     // each texel's rotation
};

// Each texel's true shading normal: the samples header's `true_normals` (written when they
// differ from the records': a normal map, or normal noise), else the texel record's normal.
std::vector<Vec3> true_normals(const fit::SamplesFile& f);
// Each texel's mesh normal: the header's `mesh_normals` (written with normal noise), else
// the texel record's normal.
std::vector<Vec3> mesh_normals(const fit::SamplesFile& f);
// A texel's tangent frame as the samples file defines it (bitangent = normal x tangent).
Frame texel_frame(const fit::TexelRecord& r);
// The normal the pipeline ended with: the record's normal turned by the fitted offset.
Vec3 fitted_normal(const fit::TexelRecord& r, const fit::Params& p);

// The minimal rotation from a texel's mesh normal to the normal it shades with (identity when
// they agree): what each texel's shading applies to the mesh frame.
glm::dmat3 normal_rotation(const Vec3& mesh_normal, const Vec3& normal);
// The rotation a blend of n rotations applies (quat(k): the k-th as a unit quaternion, w[k] its
// weight): the normalised weighted sum, each quaternion taken on the sum's hemisphere of the
// double cover. TexelMap blends its texels' rotations so; the refinement with one replaced.
template <class QuatOf>
glm::dmat3 blend_rotations(const double* w, int n, QuatOf&& quat) {
  double total = 0;
  for (int k = 0; k < n; ++k) total += w[k];
  glm::dquat q(0, 0, 0, 0);
  for (int k = 0; k < n; ++k) {
    const double wk = w[k] / total;
    const glm::dquat& qk = quat(k);
    q += (glm::dot(q, qk) < 0 ? -wk : wk) * qk;
  }
  return glm::mat3_cast(glm::normalize(q));
}
// Shading from a finished fit (valid where the texel was fitted).
std::vector<TexelShading> fitted_shading(const fit::SamplesFile& f, const fit::SurfaceFit& fit);
// The scene's true material at each texel's uv (no rotation), valid where `valid[i]`: the
// reference that shows what texel quantisation alone costs.
std::vector<TexelShading> truth_shading(const fit::SamplesFile& f, const Scene& scene, const std::vector<bool>& valid);

}  // namespace cider::eval
