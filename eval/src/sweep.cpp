#include "cider/eval/sweep.h"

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

json run_sweep(const std::string& config_path, const SweepOptions& o) {
  std::ifstream cf(config_path);
  if (!cf) throw Error(config_path, "cannot open the sweep file");
  json cfg = json::parse(cf, nullptr, false);
  if (cfg.is_discarded() || !cfg.is_object()) throw Error(config_path, "not a JSON object");
  for (const auto& [k, v] : cfg.items())
    if (k != "name" && k != "scene" && k != "rig" && k != "base" && k != "grid" && k != "comment")
      throw Error(config_path, "unknown key \"" + k + "\"");
  const fs::path here = fs::path(config_path).parent_path();
  auto rel = [&](const std::string& p) { return fs::path(p).is_absolute() ? p : (here / p).lexically_normal().string(); };
  if (!cfg.contains("scene")) throw Error(config_path, "names no scene");
  const std::string scene = rel(cfg["scene"].get<std::string>());
  const std::string rig_path = rel(cfg.value("rig", std::string("rig_default.json")));
  const json base = cfg.value("base", json::object());
  const json grid = cfg.value("grid", json::object());
  static const std::set<std::string> kGridAxes = {"noise_gain", "normal_noise_deg", "camera_error_deg", "camera_error_mm",
                                                   "cameras", "atlas", "methods", "max_generations", "seed",
                                                   "samples_per_texel"};
  for (const auto& [k, v] : grid.items())
    if (!kGridAxes.count(k)) throw Error(config_path, "grid: unknown axis \"" + k + "\"");
  for (const auto& [k, v] : base.items())
    if (k != "atlas" && k != "cameras" && k != "preset" && k != "min_samples" && k != "max_generations" && k != "spp" &&
        k != "white_level" && k != "budget" && k != "texel_filter")
      throw Error(config_path, "base: unknown key \"" + k + "\"");

  PipelineOptions b;
  b.scene = scene;
  b.rig = rig_path;
  b.atlas = base.value("atlas", 32);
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
  b.progress = o.progress;
  b.plots = false;

  const auto gains = axis<double>(grid, "noise_gain", 0.0, config_path);
  const auto nnoise = axis<double>(grid, "normal_noise_deg", 0.0, config_path);
  const auto cam_deg = axis<double>(grid, "camera_error_deg", 0.0, config_path);
  const auto cam_mm = axis<double>(grid, "camera_error_mm", 0.0, config_path);
  const auto cams = axis<std::string>(grid, "cameras", b.cameras, config_path);
  const auto atlases = axis<int>(grid, "atlas", b.atlas, config_path);
  const auto max_samples = axis<int>(grid, "samples_per_texel", 0, config_path);
  std::vector<std::optional<int>> budgets{b.max_generations};
  if (grid.contains("max_generations")) {
    budgets.clear();
    for (int g : axis<int>(grid, "max_generations", 0, config_path)) budgets.push_back(g);
  }
  const auto seeds = axis<uint64_t>(grid, "seed", 1, config_path);
  const auto method_names = axis<std::string>(grid, "methods", std::string("cider"), config_path);
  std::vector<MethodSpec> methods;
  for (const auto& m : method_names) methods.push_back(MethodSpec::parse(m));

  // A white diffuser facing the lamp at the arm radius (the tone convention at white level 1).
  const double white_radiance = tone_for(Rig::load(rig_path), 1.0).peak_radiance;

  const fs::path out(o.out_dir);
  fs::create_directories(out);
  const std::string state = (out / "sweep-state.json").string();
  json rows = json::array();
  // One row per (point, method): the axes, then the report's numbers.
  static const char* const kAxes[] = {"point", "noise_gain", "relative_noise_at_white", "normal_noise_deg",
                                      "camera_error_deg", "camera_error_mm", "cameras", "atlas", "samples_per_texel",
                                      "max_generations", "seed", "method"};
  static const char* const kMetrics[] = {"psnr_train_db", "psnr_heldout_db", "psnr_train_truth_at_texels_db",
                                         "psnr_train_reachable_db",
                                         "brdf_relative_rmse", "brdf_relative_rmse_observed", "rho_d_abs_error",
                                         "normal_error_deg", "fit_wall_s", "evals_per_texel", "seconds_per_texel",
                                         "texels_fitted"};
  // With base.budget, each rung's PSNR (null without it).
  static const char* const kBudgetRungs[] = {"truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras",
                                             "as_measured"};
  // The grid, walked as an odometer (the last axis fastest).
  const std::vector<size_t> sizes = {gains.size(), nnoise.size(), cam_deg.size(), cam_mm.size(), cams.size(),
                                     atlases.size(), max_samples.size(), budgets.size(), seeds.size()};
  size_t total = 1;
  for (size_t n : sizes) total *= n;
  std::vector<size_t> at(sizes.size(), 0);
  for (size_t index = 0; index < total; ++index) {
    {
      size_t rest = index;
      for (size_t a = sizes.size(); a-- > 0;) at[a] = rest % sizes[a], rest /= sizes[a];
    }
    const double gain = gains[at[0]], nn = nnoise[at[1]], cdeg = cam_deg[at[2]], cmm = cam_mm[at[3]];
    const std::string& cam = cams[at[4]];
    const int atlas = atlases[at[5]], max_s = max_samples[at[6]];
    const std::optional<int> budget = budgets[at[7]];
    const int budget_shown = budget.value_or(0);  // folder names and rows: 0 = the presets' budget
    const uint64_t seed = seeds[at[8]];
    PipelineOptions p = b;
    p.noise_gain = gain;
    p.normal_noise_deg = nn;
    p.camera_error_deg = cdeg;
    p.camera_error_mm = cmm;
    p.cameras = cam;
    p.atlas = atlas;
    p.max_samples = max_s;
    p.max_generations = budget;
    p.fit_seed = seed;
    p.methods = methods;
    const std::string render_key = "noise_" + tag(gain);
    const std::string samples_key =
        render_key + "_cam_" + cam + "_nn_" + tag(nn) +
        (cdeg > 0 || cmm > 0 ? "_camerr_" + tag(cdeg) + "deg_" + tag(cmm) + "mm" : std::string()) + "_atlas_" +
        std::to_string(atlas) + (max_s > 0 ? "_max_" + std::to_string(max_s) : std::string());
    const std::string point = samples_key + "_gen_" + std::to_string(budget_shown) + "_seed_" + std::to_string(seed);
    p.capture_dir = (out / "renders" / render_key / "capture").string();
    p.samples_path = (out / "samples" / samples_key / "samples.bin").string();
    p.out_dir = (out / "points" / point).string();
    p.state_file = state;
    std::fprintf(stderr, "[sweep] point %zu/%zu: %s\n", index + 1, total, point.c_str());
    PipelineResult r = run_pipeline(p);
    for (const json& m : r.report.at("methods")) {
      json row = {{"point", point}, {"noise_gain", gain},
                  {"relative_noise_at_white", gain > 0 ? 1.0 / std::sqrt(gain * white_radiance) : 0.0},
                  {"normal_noise_deg", nn}, {"camera_error_deg", cdeg}, {"camera_error_mm", cmm}, {"cameras", cam},
                  {"atlas", atlas}, {"samples_per_texel", max_s}, {"max_generations", budget_shown}, {"seed", seed},
                  {"method", m["name"]}};
      for (const char* k : kMetrics) row[k] = m.value(k, json(nullptr));
      for (const char* rung : kBudgetRungs)
        for (const char* split : {"train", "heldout"}) {
          const json* v = m.contains("budget") && m["budget"].contains(rung) ? &m["budget"][rung] : nullptr;
          row[std::string("budget_") + rung + "_" + split + "_db"] =
              v ? v->value(std::string("psnr_") + split + "_db", json(nullptr)) : json(nullptr);
        }
      rows.push_back(row);
    }
  }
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
  json result = {{"format", "cider-sweep"}, {"format_version", 1}, {"config", cfg}, {"config_file", config_path},
                 {"rows", rows},
                 {"notes", {{"relative_noise_at_white", "1/sqrt(gain * L_white): shot noise of a white diffuser facing the lamp"},
                            {"parallelism", "grid points run one after another; every stage is parallel inside (oneTBB)"}}}};
  write_file_atomic((out / "sweep.json").string(), result.dump(2) + "\n");
  write_file_atomic((out / "sweep.csv").string(), csv);
  if (o.plots) {
    result["plots"] = make_plots((fs::absolute(out) / "sweep.json").string());
    write_file_atomic((out / "sweep.json").string(), result.dump(2) + "\n");
  }
  return result;
}

}  // namespace cider::eval
