#include "cider/eval/sweep.h"

#include "cider/eval/slurm.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <optional>
#include <set>
#include <sstream>

#include "cider/error.h"
#include "cider/eval/evaluate.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/eval/pipeline.h"
#include "cider/eval/report.h"
#include "cider/rig.h"

namespace cider::eval {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string tag(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}

template <class T>
std::vector<T> axis(const json& grid, const char* key, T fallback, const std::string& src) {
  if (!grid.contains(key)) return {fallback};
  const json& a = grid[key];
  if (!a.is_array() || a.empty()) throw Error(src, std::string("grid.") + key + " must be a non-empty array");
  std::vector<T> out;
  try {
    for (const json& v : a) out.push_back(v.get<T>());
  } catch (const json::exception& e) {
    throw Error(src, std::string("grid.") + key + ": " + e.what());
  }
  return out;
}


}  // namespace

namespace {

// One row per (point, method): the axes, then the report's numbers.
const char* const kAxes[] = {"point", "scene", "rig", "noise_gain", "relative_noise_at_white", "normal_noise_deg",
                             "camera_error_deg", "camera_error_mm", "cameras", "atlas", "patch_texel_m", "samples_per_texel",
                             "max_generations", "seed", "method"};
const char* const kMetrics[] = {"psnr_train_db", "psnr_heldout_db", "psnr_train_truth_at_texels_db",
                                "psnr_train_reachable_db",
                                "brdf_relative_rmse", "brdf_relative_rmse_observed", "rho_d_abs_error",
                                "normal_error_deg", "fit_wall_s", "evals_per_texel", "seconds_per_texel",
                                "texels_fitted", "captures", "render_s"};
// With base.budget, each rung's PSNR (null without it).
const char* const kBudgetRungs[] = {"truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras",
                                    "as_measured"};

// A sweep file read and checked: the base options and each axis's values.
struct SweepGrid {
  json cfg;
  std::string rig_path;
  PipelineOptions base;
  std::vector<double> gains, normal_noise, camera_deg, camera_mm;
  std::vector<std::string> cameras;
  std::vector<int> atlases, max_samples;
  std::vector<double> patch_sizes;
  std::vector<std::optional<int>> budgets;
  std::vector<uint64_t> seeds;
  std::vector<MethodSpec> methods;
  std::vector<std::string> scenes;  // resolved paths; one unless the grid has a "scene" axis
  bool scene_axis = false;
  struct RigVariant {
    std::string name;
    json patch;  // null: the rig file as it is
  };
  std::vector<RigVariant> rigs;  // one (the file's) unless the grid has a "rig" axis
  bool rig_axis = false;
};

// The grid's "rig" axis: [{"name": "...", "patch": {...}}, ...], each patch a JSON merge patch
// on the rig file (checked when the sweep starts), names unique and usable in folder names.
std::vector<SweepGrid::RigVariant> rig_variants(const json& axis, const std::string& src) {
  if (!axis.is_array() || axis.empty()) throw Error(src, "grid.rig: expected a non-empty array of {\"name\", \"patch\"}");
  std::vector<SweepGrid::RigVariant> out;
  for (const json& v : axis) {
    if (!v.is_object() || !v.contains("name") || !v["name"].is_string() || !v.contains("patch") || !v["patch"].is_object())
      throw Error(src, "grid.rig: each variant is {\"name\": string, \"patch\": object}, found " + v.dump());
    for (const auto& [k, _] : v.items())
      if (k != "name" && k != "patch" && k != "comment") throw Error(src, "grid.rig: unknown key \"" + k + "\"");
    const std::string name = v["name"].get<std::string>();
    if (name.empty() || name.find_first_not_of("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-") != std::string::npos)
      throw Error(src, "grid.rig: variant name \"" + name + "\" must be letters, digits, '_' or '-'");
    for (const auto& o : out)
      if (o.name == name) throw Error(src, "grid.rig: two variants named \"" + name + "\"");
    out.push_back({name, v["patch"].empty() ? json(nullptr) : v["patch"]});
  }
  return out;
}

SweepGrid read_sweep(const std::string& config_path) {
  SweepGrid g;
  std::ifstream cf(config_path);
  if (!cf) throw Error(config_path, "cannot open the sweep file");
  g.cfg = json::parse(cf, nullptr, false);
  const json& cfg = g.cfg;
  if (cfg.is_discarded() || !cfg.is_object()) throw Error(config_path, "not a JSON object");
  for (const auto& [k, v] : cfg.items())
    if (k != "name" && k != "scene" && k != "rig" && k != "base" && k != "grid" && k != "comment")
      throw Error(config_path, "unknown key \"" + k + "\"");
  const fs::path here = fs::path(config_path).parent_path();
  auto rel = [&](const std::string& p) { return fs::path(p).is_absolute() ? p : (here / p).lexically_normal().string(); };
  const json grid_in = cfg.value("grid", json::object());
  g.scene_axis = grid_in.is_object() && grid_in.contains("scene");
  if (!cfg.contains("scene") && !g.scene_axis) throw Error(config_path, "names no scene (a \"scene\" or a grid axis \"scene\")");
  if (cfg.contains("scene") && g.scene_axis) throw Error(config_path, "names a \"scene\" and a grid axis \"scene\"; choose one");
  g.rig_path = rel(cfg.value("rig", std::string("rig_default.json")));
  const json base = cfg.value("base", json::object());
  const json grid = cfg.value("grid", json::object());
  static const std::set<std::string> kGridAxes = {"noise_gain", "normal_noise_deg", "camera_error_deg", "camera_error_mm",
                                                   "cameras", "atlas", "patch_texel_m", "methods", "max_generations",
                                                   "seed", "samples_per_texel", "scene", "rig"};
  for (const auto& [k, v] : grid.items())
    if (!kGridAxes.count(k)) throw Error(config_path, "grid: unknown axis \"" + k + "\"");
  for (const auto& [k, v] : base.items())
    if (k != "atlas" && k != "patch_texel_m" && k != "cameras" && k != "preset" && k != "min_samples" && k != "max_generations" && k != "spp" &&
        k != "white_level" && k != "budget" && k != "texel_filter")
      throw Error(config_path, "base: unknown key \"" + k + "\"");

  PipelineOptions& b = g.base;
  for (const std::string& sc : g.scene_axis ? axis<std::string>(grid, "scene", "", config_path)
                                            : std::vector<std::string>{cfg["scene"].get<std::string>()})
    g.scenes.push_back(rel(sc));
  for (size_t i = 0; i < g.scenes.size(); ++i)
    for (size_t j = 0; j < i; ++j)
      if (fs::path(g.scenes[i]).stem() == fs::path(g.scenes[j]).stem())
        throw Error(config_path, "grid.scene: two scenes named \"" + fs::path(g.scenes[i]).stem().string() + "\"");
  b.scene = g.scenes[0];
  b.rig = g.rig_path;
  b.atlas = base.value("atlas", 32);
  try {
    b.patch_texel_m = base.value("patch_texel_m", 0.0);
  } catch (const json::exception&) {
    throw Error(config_path, "base.patch_texel_m must be a number (m; 0: two pixel footprints)");
  }
  b.cameras = base.value("cameras", std::string("true"));
  b.default_preset = base.value("preset", std::string("fast"));
  try {
    if (base.contains("min_samples")) b.min_samples = base["min_samples"].get<int>();
    if (base.contains("max_generations")) b.max_generations = base["max_generations"].get<int>();
    if (base.contains("spp")) b.spp = base["spp"].get<int>();
    b.white_level = base.value("white_level", 0.5);
  } catch (const json::exception&) {
    throw Error(config_path, "base.min_samples, max_generations and spp must be integers, white_level a number");
  }
  try {
    b.budget = base.value("budget", false);
    b.texel_filter = base.value("texel_filter", std::string("bilinear"));
  } catch (const json::exception&) {
    throw Error(config_path, "base.budget must be true or false, base.texel_filter a string");
  }
  parse_texel_filter(b.texel_filter, config_path + ": base.texel_filter");
  b.plots = false;

  g.gains = axis<double>(grid, "noise_gain", 0.0, config_path);
  g.normal_noise = axis<double>(grid, "normal_noise_deg", 0.0, config_path);
  g.camera_deg = axis<double>(grid, "camera_error_deg", 0.0, config_path);
  g.camera_mm = axis<double>(grid, "camera_error_mm", 0.0, config_path);
  g.cameras = axis<std::string>(grid, "cameras", b.cameras, config_path);
  g.atlases = axis<int>(grid, "atlas", b.atlas, config_path);
  g.patch_sizes = axis<double>(grid, "patch_texel_m", b.patch_texel_m, config_path);
  g.max_samples = axis<int>(grid, "samples_per_texel", 0, config_path);
  g.budgets = {b.max_generations};
  if (grid.contains("max_generations")) {
    g.budgets.clear();
    for (int n : axis<int>(grid, "max_generations", 0, config_path)) g.budgets.push_back(n);
  }
  g.seeds = axis<uint64_t>(grid, "seed", 1, config_path);
  for (const auto& m : axis<std::string>(grid, "methods", std::string("cider"), config_path))
    g.methods.push_back(MethodSpec::parse(m));
  g.rig_axis = grid.contains("rig");
  g.rigs = g.rig_axis ? rig_variants(grid["rig"], config_path)
                      : std::vector<SweepGrid::RigVariant>{{fs::path(g.rig_path).stem().string(), nullptr}};
  if (g.rig_axis)
    for (const auto& v : g.rigs) {  // refused before any point runs
      PipelineOptions check = b;
      check.rig_patch = v.patch;
      check.rig_variant = v.name;
      pipeline_rig(check);
    }
  return g;
}

// sweep.csv: kAxes, kMetrics and the budget rungs' PSNR per row (empty cells for null).
std::string sweep_csv(const json& rows) {
  auto cell = [](const json& v) {
    if (v.is_string()) return v.get<std::string>();
    if (!v.is_number()) return std::string();  // null: no value
    char b[40];
    std::snprintf(b, sizeof b, "%.6g", v.get<double>());
    return std::string(b);
  };
  auto line = [&](const json& row) {  // null: the header
    std::string l;
    auto put = [&](const char* k) {
      if (!l.empty()) l += ',';
      l += row.is_null() ? std::string(k) : cell(row[k]);
    };
    for (const char* k : kAxes) put(k);
    for (const char* k : kMetrics) put(k);
    for (const char* rung : kBudgetRungs)
      for (const char* split : {"train", "heldout"}) {
        const std::string k = std::string("budget_") + rung + "_" + split + "_db";
        put(k.c_str());
      }
    return l + '\n';
  };
  std::string csv = line(nullptr);
  for (const json& row : rows) csv += line(row);
  return csv;
}

// The report's numbers of one method at one point, after the point's axes.
json sweep_row(json row, const json& method) {
  row["method"] = method["name"];
  for (const char* k : kMetrics) row[k] = method.value(k, json(nullptr));
  for (const char* rung : kBudgetRungs)
    for (const char* split : {"train", "heldout"}) {
      const json* v = method.contains("budget") && method["budget"].contains(rung) ? &method["budget"][rung] : nullptr;
      row[std::string("budget_") + rung + "_" + split + "_db"] =
          v ? v->value(std::string("psnr_") + split + "_db", json(nullptr)) : json(nullptr);
    }
  return row;
}

}  // namespace

int sweep_task_memory_mb(const std::string& config_path) {
  const SweepGrid g = read_sweep(config_path);
  int mb = 0;
  for (const auto& v : g.rigs) {
    PipelineOptions p = g.base;
    p.rig_patch = v.patch;
    p.rig_variant = v.name;
    mb = std::max(mb, estimate_task_memory_mb(pipeline_rig(p)));
  }
  return mb;
}

json run_sweep(const std::string& config_path, const SweepOptions& o) {
  const SweepGrid g = read_sweep(config_path);
  PipelineOptions b = g.base;
  b.progress = o.progress;
  b.until = o.until;
  b.shard = o.shard;
  // A white diffuser facing the lamp at the arm radius (the tone convention at white level 1).
  const double white_radiance = tone_for(Rig::load(g.rig_path), 1.0).peak_radiance;

  const fs::path out(o.out_dir);
  const FolderLock lock(out, !o.shard.whole(), "cider sweep");
  const std::string state = (out / "sweep-state.json").string();
  json rows = json::array();
  // The grid, walked as an odometer (the last axis fastest).
  const std::vector<size_t> sizes = {g.gains.size(),   g.normal_noise.size(), g.camera_deg.size(),
                                     g.camera_mm.size(), g.cameras.size(),    g.atlases.size(),
                                     g.max_samples.size(), g.budgets.size(),  g.seeds.size(), g.scenes.size(),
                                     g.rigs.size(),        g.patch_sizes.size()};
  size_t total = 1;
  for (size_t n : sizes) total *= n;
  std::vector<size_t> at(sizes.size(), 0);
  for (size_t index = 0; index < total; ++index) {
    {
      size_t rest = index;
      for (size_t a = sizes.size(); a-- > 0;) at[a] = rest % sizes[a], rest /= sizes[a];
    }
    const double gain = g.gains[at[0]], nn = g.normal_noise[at[1]], cdeg = g.camera_deg[at[2]], cmm = g.camera_mm[at[3]];
    const std::string& cam = g.cameras[at[4]];
    const int atlas = g.atlases[at[5]], max_s = g.max_samples[at[6]];
    const std::optional<int> budget = g.budgets[at[7]];
    const int budget_shown = budget.value_or(0);  // folder names and rows: 0 = the presets' budget
    const uint64_t seed = g.seeds[at[8]];
    const std::string& scene = g.scenes[at[9]];
    const std::string scene_name = fs::path(scene).stem().string();
    const SweepGrid::RigVariant& rig = g.rigs[at[10]];
    const double patch = g.patch_sizes[at[11]];
    PipelineOptions p = b;
    p.scene = scene;
    p.rig_patch = rig.patch;
    p.rig_variant = rig.name;
    p.noise_gain = gain;
    p.normal_noise_deg = nn;
    p.camera_error_deg = cdeg;
    p.camera_error_mm = cmm;
    p.cameras = cam;
    p.atlas = atlas;
    p.patch_texel_m = patch;
    p.max_samples = max_s;
    p.max_generations = budget;
    p.fit_seed = seed;
    p.methods = g.methods;
    // With a scene (rig) axis every folder starts with the scene's (variant's) name.
    const std::string render_key = (g.scene_axis ? scene_name + "_" : std::string()) +
                                   (g.rig_axis ? "rig_" + rig.name + "_" : std::string()) + "noise_" + tag(gain);
    const std::string samples_key =
        render_key + "_cam_" + cam + "_nn_" + tag(nn) +
        (cdeg > 0 || cmm > 0 ? "_camerr_" + tag(cdeg) + "deg_" + tag(cmm) + "mm" : std::string()) + "_atlas_" +
        (atlas == 0 ? std::string("auto") : std::to_string(atlas)) + (patch > 0 ? "_patch_" + tag(patch * 1e3) + "mm" : std::string()) +
        (max_s > 0 ? "_max_" + std::to_string(max_s) : std::string());
    const std::string point = samples_key + "_gen_" + std::to_string(budget_shown) + "_seed_" + std::to_string(seed);
    p.capture_dir = (out / "renders" / render_key / "capture").string();
    p.samples_path = (out / "samples" / samples_key / "samples.bin").string();
    p.out_dir = (out / "points" / point).string();
    p.state_file = state;
    std::fprintf(stderr, "[sweep] point %zu/%zu: %s\n", index + 1, total, point.c_str());
    const PipelineResult r = run_pipeline(p);
    if (o.until != "report") continue;  // no report yet: the rows come with the run that merges
    const json axes = {{"point", point}, {"scene", scene_name}, {"rig", rig.name}, {"noise_gain", gain},
                       {"relative_noise_at_white", gain > 0 ? 1.0 / std::sqrt(gain * white_radiance) : 0.0},
                       {"normal_noise_deg", nn}, {"camera_error_deg", cdeg}, {"camera_error_mm", cmm}, {"cameras", cam},
                       {"atlas", atlas}, {"patch_texel_m", patch}, {"samples_per_texel", max_s}, {"max_generations", budget_shown}, {"seed", seed}};
    for (const json& m : r.report.at("methods")) {
      json row = sweep_row(axes, m);
      row["captures"] = r.captures;
      row["render_s"] = r.render_seconds;
      rows.push_back(std::move(row));
    }
  }
  if (o.until != "report") return {{"rows", rows}};
  json result = {{"format", "cider-sweep"}, {"format_version", 1}, {"software", software_json()}, {"config", g.cfg}, {"config_file", config_path},
                 {"rows", rows},
                 {"notes", {{"relative_noise_at_white", "1/sqrt(gain * L_white): shot noise of a white diffuser facing the lamp"},
                            {"parallelism", "grid points run one after another; every stage is parallel inside (oneTBB)"}}}};
  write_file_atomic((out / "sweep.json").string(), result.dump(2) + "\n");
  write_file_atomic((out / "sweep.csv").string(), sweep_csv(rows));
  if (o.plots) {
    result["plots"] = make_plots((fs::absolute(out) / "sweep.json").string());
    write_file_atomic((out / "sweep.json").string(), result.dump(2) + "\n");
  }
  return result;
}

}  // namespace cider::eval
