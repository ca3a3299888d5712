// cider fit, cider samples synth, cider bench fit.
#include <cstdio>
#include <iostream>
#include <memory>
#include <optional>

#include "cider/files.h"
#include "cider/fit/bench_fit.h"
#include "cider/fit/surface.h"
#include "cider/fit/synthetic_file.h"
#include "commands.h"

namespace cider::cli {
namespace {

std::vector<std::string> family_list() {
  std::vector<std::string> out;
  for (Family f : families()) out.push_back(to_string(f));
  return out;
}

// The fit options that replace one field of a preset's settings (unset: the preset's).
struct FitOverrides {
  std::optional<int> lobes, population, generations, stall, polish_every, polish_patience, min_samples, tile;
  std::optional<long long> seed;
  std::optional<double> weight_relative;
  std::optional<int> share_neighbours;
  std::string de_objective, family, sample_weights;
  bool normals = false, polish = false, peak_bound = false, select_model = false, share_lobes = false;

  void add_to(CLI::App* c) {
    c->add_option("--family", family, "reflectance family to fit: " + family_names() + " (default lafortune; docs/fitting.md)")
        ->check(CLI::IsMember(family_list()));
    c->add_option("--lobes", lobes, "number of Lafortune lobes, 1 or 2 (default: the preset's; microfacet: 1)")->check(CLI::Range(1, 2));
    c->add_flag("--normals", normals, "co-estimate each texel's normal (theta, phi)");
    c->add_flag("--select-model", select_model,
                "choose per texel 0 .. --lobes lobes and (with --normals) whether to estimate the normal, by "
                "cross-validation over its samples (docs/fitting.md)");
    c->add_flag("--share-lobes", share_lobes,
                "after the per-texel fits, give each texel's unseen lobe the shape seen by texels near in rho_d "
                "whose lobes best predict its samples (docs/fitting.md)");
    c->add_option("--share-neighbours", share_neighbours, "texels a shared lobe is the mean of, chosen among 4x as many nearest in rho_d (default 8)");
    c->add_option("--population", population, "override the jDE population");
    c->add_option("--max-generations", generations, "override the jDE generation limit");
    c->add_option("--stall", stall, "override the generations without improvement before stopping (0 = never)");
    c->add_flag("--polish", polish, "polish the best DE individual with LM");
    c->add_option("--polish-every", polish_every,
                  "LM-polish the DE's best every N generations, stop when that stops improving (0 = off; default: the preset's)");
    c->add_option("--polish-patience", polish_patience, "polishes in a row without improvement before stopping (default: the preset's)");
    c->add_option("--de-objective", de_objective, "precision of the objective DE selects by: float or double (default: the preset's)")
        ->check(CLI::IsMember({"float", "double"}));
    c->add_flag("--peak-bound", peak_bound, "hold each lobe's peak at most (n + 2) / (2 pi) (docs/fitting.md)");
    c->add_option("--sample-weights", sample_weights,
                  "none, or sigma: weight each sample by 1 / (sigma^2 + (relative x level)^2), sigma from the "
                  "samples file (docs/fitting.md; default: the preset's)")
        ->check(CLI::IsMember({"none", "sigma"}));
    c->add_option("--weight-relative", weight_relative,
                  "the part of each sample's uncertainty its sigma cannot see, relative to its level (default 0.1)");
    c->add_option("--min-samples", min_samples, "texels with fewer samples are not fitted (default 20)");
    c->add_option("--tile", tile, "texels per tile (one CIDER case base per tile; default 64)");
    c->add_option("--seed", seed, "seed of every random choice (default 1)")->check(seed_check());
  }

  // The preset's settings with each given option replacing its field, checked as a fit.json's are.
  fit::FitSettings apply(const std::string& preset, fit::Method method) const {
    fit::FitSettings fs = fit::preset(preset, method);
    std::string given;
    auto take = [&](const std::optional<int>& v, int& field, const char* option) {
      if (!v) return;
      field = *v;
      given += std::string(given.empty() ? "" : " ") + option + " " + std::to_string(*v);
    };
    if (!family.empty()) {
      fs.model.family = parse_family(family, "--family");
      if (fs.model.family == Family::Microfacet) fs.model.lobes = 1;  // its one specular lobe
      given += "--family " + family;
    }
    take(lobes, fs.model.lobes, "--lobes");
    take(population, fs.jde.population, "--population");
    take(generations, fs.jde.max_generations, "--max-generations");
    take(stall, fs.jde.stall_generations, "--stall");
    take(polish_every, fs.polish_every, "--polish-every");
    take(polish_patience, fs.polish_patience, "--polish-patience");
    take(min_samples, fs.min_samples, "--min-samples");
    take(tile, fs.tile_texels, "--tile");
    fs.model.normals = normals;
    fs.select_model = select_model;
    fs.share_lobes = share_lobes;
    if (share_neighbours) fs.share_neighbours = *share_neighbours;
    if (seed) fs.seed = uint64_t(*seed);
    if (polish) fs.polish = true;
    if (!de_objective.empty()) fs.de_objective = fit::parse_precision(de_objective, "--de-objective");
    if (peak_bound) fs.model.peak_bound = true;
    if (!sample_weights.empty()) fs.sample_weights.mode = fit::parse_sample_weighting(sample_weights, "--sample-weights");
    if (weight_relative) fs.sample_weights.relative = *weight_relative;
    fs.validate(given.empty() ? "fit preset " + preset : given);
    return fs;
  }
};

void print_fit_summary(const fit::SurfaceFitSummary& s, const fit::FitSettings& fs, const std::string& out) {
  if (!s.merged) {
    std::printf("fit: shard: %zu texels fitted now -> %s (not merged)\n", s.fitted, out.c_str());
    return;
  }
  std::printf("fit: %zu texels (%zu fitted now, %zu with too few samples, %zu tiles were already done) -> %s\n", s.texels,
              s.fitted, s.too_few, s.tiles_done_before, out.c_str());
  if (s.poor_fit || s.underdetermined || s.lobe_unobserved)
    std::printf("fit: of the fitted, %zu with a lobe no sample saw near its peak, %zu poor fits (residual RMS above "
                "%.1f x the samples' RMS), %zu underdetermined (fewer residuals than parameters): status column "
                "of texels.csv\n",
                s.lobe_unobserved, s.poor_fit, fit::kPoorFitRatio, s.underdetermined);
  std::printf("fit: %s %s (%s), %.2f s, %llu objective evaluations\n", fit::to_string(fs.method), fs.preset.c_str(),
              fs.model.describe().c_str(), s.seconds, (unsigned long long)s.evaluations);
}

}  // namespace

Command add_fit(CLI::App& app) {
  struct Args {
    std::string samples, method = "cider", preset = "paper-ceramic";
    FitOverrides overrides;
    fit::SurfaceFitOptions o;
    bool quiet = false;
    std::string shard;
  };
  auto a = std::make_shared<Args>();
  const auto methods = fit::method_names(), presets = fit::preset_names();
  CLI::App* c = app.add_subcommand("fit", "fit the reflectance model to every texel of a samples file");
  c->add_option("samples", a->samples, "samples file (docs/samples-format.md)")->required()->check(CLI::ExistingFile);
  c->add_option("--out", a->o.out_dir, "output folder (fit.json, texels.csv, tiles/)")->required();
  c->add_option("--method", a->method, fit::name_list(methods))->capture_default_str()->check(CLI::IsMember(methods));
  c->add_option("--preset", a->preset, fit::name_list(presets) + " (docs/fitting.md)")
      ->capture_default_str()->check(CLI::IsMember(presets));
  a->overrides.add_to(c);
  c->add_flag("--resume", a->o.resume, "continue an interrupted fit with the same samples and settings");
  c->add_flag("--force", a->o.force, "replace a fit of other samples or settings (with --resume: only then)");
  c->add_flag("--quiet", a->quiet, "no progress line");
  c->add_option("--shard", a->shard,
                "I/N: fit only tile t with t mod N = I, beside the other shards' processes; a fit with --resume and "
                "no --shard then merges them (docs/pipeline.md)");
  return {c, [a] {
            const fit::FitSettings fs = a->overrides.apply(a->preset, fit::parse_method(a->method));
            if (!a->shard.empty()) a->o.shard = Shard::parse(a->shard, "--shard");
            a->o.progress = !a->quiet;
            print_fit_summary(fit::fit_samples_file(a->samples, fs, a->o), fs, a->o.out_dir);
            return 0;
          }};
}

// The registries as markdown tables: docs/fitting.md holds this output (checked by
// tests/docs_commands.py).
Command add_methods(CLI::App& app) {
  CLI::App* c = app.add_subcommand("methods", "list the registered fitting methods, presets and reflectance families");
  return {c, [] {
    std::printf("| method | what it is | population-based | case base | peak bound in `cider run` |\n|---|---|---|---|---|\n");
    auto yes = [](bool b) { return b ? "yes" : "no"; };
    for (const fit::MethodInfo& m : fit::methods())
      std::printf("| `%s` | %s | %s | %s | %s |\n", m.name, m.summary, yes(m.population_based), yes(m.case_base),
                  yes(m.peak_bound));
    std::printf("\n| preset | lobes (LM / others) |\n|---|---|\n");
    for (const std::string& p : fit::preset_names())
      std::printf("| `%s` | %d / %d |\n", p.c_str(), fit::preset(p, fit::Method::LM).model.lobes,
                  fit::preset(p, fit::Method::JDE).model.lobes);
    std::printf("\n| suffix | what it does |\n|---|---|\n");
    for (const fit::MethodSuffix& x : fit::method_suffixes()) std::printf("| `%s` | %s |\n", x.text, x.summary);
    std::printf("\n| family | model |\n|---|---|\n");
    for (Family f : families()) std::printf("| `%s` | %s |\n", to_string(f), family_summary(f));
    return 0;
  }};
}

Command add_samples_synth(CLI::App& samples) {
  struct Args {
    std::string out;
    int grid = 16, lobes = 2;
    double noise = 0;
    long long seed = 1;
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = samples.add_subcommand("synth", "write a synthetic samples file with known parameters (no rendering)");
  c->add_option("--out", a->out, "samples file to write")->required();
  c->add_option("--grid", a->grid, "grid x grid texels")->capture_default_str()->check(CLI::Range(1, 4096));
  c->add_option("--lobes", a->lobes, "lobes of the ground truth")->capture_default_str()->check(CLI::Range(1, 2));
  c->add_option("--noise", a->noise, "relative Gaussian noise on each observation")->capture_default_str();
  c->add_option("--seed", a->seed, "noise seed")->capture_default_str()->check(seed_check());
  return {c, [a] {
            const auto f = fit::synthetic_samples_file(a->grid, a->grid, a->lobes, a->noise, uint64_t(a->seed));
            const FolderLock lock = FolderLock::for_file(a->out, "cider samples synth");
            fit::write_samples(a->out, f);
            std::printf("samples: %zu texels, %zu samples -> %s (truth in the header)\n", f.texels.size(),
                        f.samples.size(), a->out.c_str());
            return 0;
          }};
}

Command add_bench_fit(CLI::App& bench) {
  struct Args {
    fit::FitBenchOptions o;
    std::string parts = "all";
  };
  auto a = std::make_shared<Args>();
  CLI::App* c = bench.add_subcommand("fit", "objective throughput, LM against TinySolver, methods on a synthetic surface");
  c->add_option("--grid", a->o.grid, "grid x grid texels for the surface part")->capture_default_str();
  c->add_option("--runs", a->o.runs, "method:preset[+normals] pairs for the surface part")->capture_default_str();
  c->add_option("--parts", a->parts, "all (throughput, lm, surface), or a comma list of throughput, lm, surface, cider")
      ->capture_default_str();
  c->add_option("--samples", a->o.samples, "samples file for the cider part (default: the synthetic surface)")
      ->check(CLI::ExistingFile);
  c->add_flag("--normals", a->o.normals, "the cider part with the normal co-estimated");
  return {c, [a] {
            if (a->parts != "all") {
              a->o.throughput = a->parts.find("throughput") != std::string::npos;
              a->o.lm_peer = a->parts.find("lm") != std::string::npos;
              a->o.surface = a->parts.find("surface") != std::string::npos;
              a->o.cider = a->parts.find("cider") != std::string::npos;
            }
            fit::bench_fit(std::cout, a->o);
            return 0;
          }};
}

}  // namespace cider::cli
