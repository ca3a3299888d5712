#pragma once
// Study sweeps, `cider sweep CONFIG` (docs/pipeline.md): a base scene and rig and a grid over
// study axes, every grid point run through the pipeline with shared stages: one capture per
// distinct render setting (sensor noise), one samples file per distinct resampling setting
// (capture, cameras, normal noise, camera error, texel density), one fit per (samples,
// method, seed).
// Every stage is recorded in OUT/sweep-state.json, so an interrupted sweep resumes and a
// finished one re-runs nothing. Writes OUT/sweep.csv and OUT/sweep.json (one row per grid
// point and method) and OUT/plots/sweep_*.png.
//
// Config (JSON):
//   { "name": "...", "scene": "scenes/figurine.gltf", "rig": "scenes/rig_default.json",
//     "base": { pipeline settings: "atlas", "patch_texel_m", "cameras", "preset", "min_samples",
//               "max_generations", "spp", "white_level" },
//     "grid": { "noise_gain": [0, 4000, 1000],      sensor gain e-/unit radiance, 0 = off
//               "normal_noise_deg": [0, 2],
//               "camera_error_deg": [0, 0.05],       every camera turned by exactly this
//               "camera_error_mm": [0, 0.5],         every camera centre moved by exactly this
//               "cameras": ["true", "estimated"],
//               "atlas": [24, 48],                   texel density
//               "patch_texel_m": [0.001, 0.002],     surface patch size of meshes without UVs
//               "samples_per_texel": [50, 200, 0],   at most this many samples per texel (0 = all)
//               "methods": ["lm", "cider:fast"],     method[:preset][+normals]
//               "max_generations": [100, 1000],      budget of the DE methods
//               "seed": [1, 2] } }
// Relative paths are relative to the config file's folder. Every axis is optional.
#include <nlohmann/json.hpp>
#include <string>

#include "cider/shard.h"

namespace cider::eval {

struct SweepOptions {
  std::string out_dir;
  bool plots = true;
  bool progress = true;
  // Every grid point's stages up to this one only (PipelineOptions::until), and of it only
  // this shard (PipelineOptions::shard); sweep.json and sweep.csv are written by a run to the
  // report without a shard, which merges.
  std::string until = "report";
  Shard shard;
};

// Runs the sweep; returns sweep.json's content. Throws cider::Error naming the config file
// and the field for an unknown key, a wrong type or an empty axis.
nlohmann::json run_sweep(const std::string& config_path, const SweepOptions& o);

// The memory a Slurm task of the sweep needs, MB: the largest estimate_task_memory_mb over the
// sweep's rig variants (the config checked as run_sweep checks it).
int sweep_task_memory_mb(const std::string& config_path);

}  // namespace cider::eval
