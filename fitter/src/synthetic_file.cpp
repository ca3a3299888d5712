#include "cider/fit/synthetic_file.h"

#include "cider/error.h"

namespace cider::fit {

SamplesFile synthetic_samples_file(int nx, int ny, int lobes, double noise_sigma, uint64_t seed) {
  if (!(noise_sigma >= 0 && noise_sigma <= 10))
    throw Error("samples synth", "noise = " + fmt(noise_sigma) + ": must be in [0, 10] (relative Gaussian noise)");
  if (nx < 1 || ny < 1 || lobes < 1 || lobes > 2)
    throw Error("samples synth", "grid must be >= 1 and lobes 1 or 2");
  SyntheticSurface s = synthetic_surface(nx, ny, lobes, noise_sigma, seed);
  SamplesFile f;
  nlohmann::json truth = nlohmann::json::array();
  for (size_t i = 0; i < s.texels.size(); ++i) {
    const TexelData& t = s.texels[i];
    TexelRecord r;
    r.id = t.id;
    r.uv[0] = float((t.id % nx + 0.5) / nx);
    r.uv[1] = float((t.id / nx + 0.5) / ny);
    f.add(r, to_records(t));
    const Params& p = s.truth[i];
    nlohmann::json lobes_j = nlohmann::json::array();
    for (int k = 0; k < p.lobe_count; ++k) lobes_j.push_back({{"C", {p.lobes[k].cx, p.lobes[k].cy, p.lobes[k].cz}}, {"n", p.lobes[k].n}});
    truth.push_back({{"rho_d", {p.rho_d[0], p.rho_d[1], p.rho_d[2]}}, {"lobes", lobes_j}});
  }
  f.header = {{"source", "synthetic"}, {"grid", {nx, ny}}, {"lobes", lobes}, {"noise_sigma_relative", noise_sigma},
              {"seed", seed}, {"frame", "texel tangent frame: x tangent, y bitangent, z normal"},
              {"directions", "default rig (4 turntable angles, 6 cameras, 4 arms x 11 lamps), both cosines >= 0.1"},
              {"truth", truth}};
  return f;
}

std::vector<Params> truth_from_header(const SamplesFile& f) {
  std::vector<Params> out;
  if (!f.header.contains("truth")) return out;
  for (const auto& t : f.header["truth"]) {
    Params p;
    for (int c = 0; c < 3; ++c) p.rho_d[c] = t["rho_d"][c].get<double>();
    p.lobe_count = int(t["lobes"].size());
    for (int k = 0; k < p.lobe_count && k < Lafortune::kMaxModelLobes; ++k) {
      const auto& l = t["lobes"][k];
      p.lobes[k] = {l["C"][0].get<double>(), l["C"][1].get<double>(), l["C"][2].get<double>(), l["n"].get<double>()};
    }
    out.push_back(p);
  }
  return out;
}

}  // namespace cider::fit
