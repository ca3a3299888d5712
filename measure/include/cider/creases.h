#pragma once
// Creases: where a mesh's shading normal jumps across an edge (flat shading, hard edges). A
// texel whose samples straddle one sees two normals at once: no single per-texel normal
// describes it, and a normal fitted there only absorbs the straddling footprint's error
// (docs/fitting.md, "Model selection"). The resampler records each texel's jump in the
// samples header (`normal_jump_deg`, docs/samples-format.md).
#include <vector>

#include "cider/resample.h"
#include "cider/scene.h"

namespace cider {

// Per texel, the largest angle (degrees) between the shading normals the two triangles of
// one edge of its mesh give at the edge's ends, over the edges within `radius` (m) of the
// texel's position; 0 where no such edge has a jump (a smoothly shaded mesh shares its
// vertex normals across edges). Edges are matched by their ends' positions, so a mesh
// whose faces do not share vertices (flat shading in glTF) is handled.
std::vector<double> normal_jumps(const Scene& scene, const std::vector<Texel>& texels, double radius);

}  // namespace cider
