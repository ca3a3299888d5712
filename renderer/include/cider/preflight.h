#pragma once
// Checks before a capture is rendered (docs/reliability.md): setups that cannot give any
// result are refused, ones that give a poor result are named, so that an hour of rendering
// does not end in an empty or misleading capture.
#include <string>
#include <vector>

#include "cider/rig.h"
#include "cider/scene.h"

namespace cider {

// Throws cider::Error(scene_path, ...) when every triangle is degenerate or no view sees any
// part of the object. Returns a warning (one sentence each) for:
//   - degenerate (zero-area) triangles, which can never be hit;
//   - views that see nothing of the object, and views in which the object runs past the
//     frame (parts of its surface project outside the image: they get no samples there);
//   - a material that reflects more energy than it receives (directional albedo above 1 in
//     some direction, estimated by importance sampling the BRDF);
//   - lamps or cameras inside the object (nearly every ray from them leaves through a
//     triangle's back), naming the turntable and lamp or the view;
//   - a rig whose every capture is held out (no training view).
// Geometry is checked by projecting ~20,000 points spread over the surface (occlusion ignored).
std::vector<std::string> preflight(const Scene& scene, const Rig& rig, const std::string& scene_path);

// The largest directional albedo max_c integral f_r(wi, wo)_c cos(theta_i) dwi over the
// outgoing directions checked (theta_o = 0, 30, 60, 75, 85 deg; phi_o = 0, 90 deg), and the
// theta_o where it is; estimated with `samples` importance samples per direction (seeded).
struct AlbedoPeak {
  double albedo = 0;
  double theta_deg = 0;
};
AlbedoPeak max_directional_albedo(const Lafortune& brdf, int samples = 4096);

}  // namespace cider
