#pragma once
// Fitting texels and whole surfaces with LM, jDE or CIDER, and the named presets.
//
// Determinism: texels are fitted in fixed tiles of `tile_texels` consecutive texels (in
// file order, which the resampler makes spatially coherent); each tile has its own case
// base and visits its texels in order; every texel's seed is derived from (seed, texel id).
// Tiles run in parallel, so results are bit-identical for any thread count.
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cider/fit/model.h"
#include "cider/fit/sample_weights.h"
#include "cider/fit/samples_file.h"
#include "cider/opt/case_base.h"
#include "cider/opt/jde.h"
#include "cider/opt/lm.h"
#include "cider/shard.h"

namespace cider::fit {

enum class Method { LM, JDE, CIDER, MultiStartLM };
// The registered methods, in the order lists show them: the name that --method, method
// lists and sweep files write, what the method is (for --help and docs), and its search.
struct TexelSearch;  // what a search is given (surface.cpp)
struct MethodInfo {
  Method method;
  const char* name;
  const char* summary;
  // Differential evolution: the fast preset projects rho_d out of its search and polishes
  // with LM.
  bool population_based;
  bool case_base;   // keeps a case base per tile and is given its nearest cases
  bool peak_bound;  // `cider run` holds its lobes to the peak bound (a global search's lobes)
  // The texel's best point in the full layout (rho_d, lobes, normal offset); fills `run`.
  std::vector<double> (*search)(const TexelSearch& search, opt::RunRecord& run);
};
const std::vector<MethodInfo>& methods();
const MethodInfo& method_info(Method m);
std::vector<std::string> method_names();
// Throws cider::Error("--method", ...) listing the registered names.
Method parse_method(const std::string& name);
const char* to_string(Method m);
// "a, b or c", for help texts and messages.
std::string name_list(const std::vector<std::string>& names);

// The precision of the objective differential evolution's selection evaluates (the reported
// objective, LM and the polish are always double): Float is objective_f32.h's kernel.
enum class Precision { Float, Double };
Precision parse_precision(const std::string& name, const std::string& source);
const char* to_string(Precision p);

// Model selection does not offer a normal to a texel whose footprint holds a crease of more
// than this (TexelData::normal_jump_deg): its samples see two normals, which no one normal
// offset describes (a tilt fitted there absorbs the straddling footprint's error).
inline constexpr double kCreaseDeg = 0.5;

struct FitSettings {
  Method method = Method::CIDER;
  std::string preset = "paper-ceramic";
  ModelSpec model;
  Bounds bounds;
  opt::JdeSettings jde;
  opt::LmSettings lm;
  int case_capacity = 40;   // methods with a case base
  int case_inject = 20;     // CIDER: cases injected; mslm: cases screened
  // mslm (multi-start LM, docs/fitting.md): LM runs from the grid_starts best points of the
  // exponent grid (grid_starts.h) and the case_starts best-screened cases, each for at most
  // first_iterations; a case's run within case_tie (relative) of the best run is preferred;
  // the chosen run continues with the full LM settings; a lobe its samples did not see is
  // dropped where the fit without it is within unseen_lobe_tie of the objective.
  struct MultiStart {
    int grid_starts = 2, case_starts = 1, first_iterations = 12;
    double case_tie = 0.05, unseen_lobe_tie = 0.1;
  } multistart;
  bool polish = false;      // LM from the best DE individual (beyond the paper)
  // Memetic stop: every polish_every generations LM polishes the DE's best; DE stops after
  // polish_patience polishes in a row that improve on the best polish by no more than 1e-6
  // relative; the best polish is the result (polish_every 0 = off; docs/fitting.md).
  int polish_every = 0;
  int polish_patience = 5;
  Precision de_objective = Precision::Float;  // jDE / CIDER selection
  // Model selection per texel (model_selection.h): `model` is the richest model a texel may
  // get; each texel is fitted with 0 .. model.lobes lobes, with and (if model.normals)
  // without the normal, cheapest first, and keeps the one its held-out samples support.
  bool select_model = false;
  int selection_folds = 5;      // K of the K-fold cross-validation over a texel's samples
  double selection_margin = 0.02;  // a richer model's held-out loss must be this fraction lower
  // A normal candidate's per-sample held-out improvement must also be this many standard errors
  // above 0 (model_selection.h, improves_consistently; 0 = off).
  double selection_normal_z = 2.0;
  int selection_lm_iterations = 200;  // LM iterations of each fold's refit (from the full-data fit)
  // Shared lobes after the per-texel fits (shared_lobes.h): a texel's unseen lobe takes the
  // mean shape of share_neighbours texels that saw theirs: of the nearest in rho_d, those
  // whose lobes best predict its samples.
  bool share_lobes = false;
  int share_neighbours = 8;
  // Each sample's least-squares weight from its sigma (sample_weights.h; none: all equal).
  SampleWeightSettings sample_weights;
  // Image-space refinement after the per-texel fits (+refine, eval/refine.h): each sample
  // compared with the model's own read of the pixels it was read from, each pixel the mean over
  // a quadrature x quadrature grid over its box shaded by the texel maps as the evaluation
  // shades them. The fitter alone cannot refine (it has no capture): fit_samples_file
  // refuses it; cider run and cider refine do it.
  struct Refine {
    bool enabled = false;
    int iterations = 6;       // relaxed sweeps (each: model reads, corrected targets, per-texel LM)
    // q x q points over each pixel's box; 0: the capture's own camera rays (an oracle for
    // studies: it needs the render seed, which no real camera gives).
    int quadrature = 2;
    double relaxation = 0.5;  // step on the read residual (1: the plain fixed point)
    int lm_iterations = 30;   // LM iterations of each texel's refit per relaxed sweep
    // Sweeps after the relaxed ones in which each texel is refitted by LM on its block of the
    // pixel objective itself (its measurements' tone residuals, the other texels held).
    int pixel_sweeps = 0;
    int pixel_lm_iterations = 5;  // LM iterations of each texel's block per pixel sweep
    // Then Levenberg-Marquardt iterations over every texel at once on the pixel objective
    // (the blocks' Jacobians joined, the step by preconditioned conjugate gradients).
    int joint_iterations = 2;
    // Views v with v mod check_views = check_views - 1 are check views: their samples are not
    // refitted to, and a step is kept only where it also fits them better (0: none).
    int check_views = 5;
    // A study option (cider refine --start-from): the config_hash of the fit of the same
    // texels whose parameters start the refinement instead of the refined fit's own (e.g. the
    // budget's perfect-samples fit: what the start costs). Empty: the refined fit's own.
    std::string start_from;
  } refine;
  int min_samples = 20;     // fewer: status too_few_samples, no fit
  int tile_texels = 64;
  uint64_t seed = 1;

  nlohmann::json to_json() const;
  // The inverse of to_json (a fit.json's "settings"); throws cider::Error(source, ...) naming
  // the field that is missing or of the wrong type.
  static FitSettings from_json(const nlohmann::json& j, const std::string& source);
  void validate(const std::string& source) const;
};

// Presets by name (docs/fitting.md):
//   paper-ceramic  jDE/CIDER: population 120, <= 2000 generations, stall 200, 2 lobes,
//                  case base 40, inject 20, double objective (no polish); LM: <= 2000
//                  iterations, 1 lobe
//   paper-plastic  jDE/CIDER: population 70, <= 1000 generations, stall 200, 1 lobe;
//                  LM: <= 2000 iterations, 1 lobe
//   fast           ours: rho_d projected out (8-dim search for 2 lobes), population 60,
//                  <= 1000 generations, stall 100, case base 40, inject 6, LM polish;
//                  2 lobes for every method
FitSettings preset(const std::string& name, Method method);
// The settings of the per-texel fit a refinement starts from: s without refine.
FitSettings without_refine(const FitSettings& s);
// Whether a and b are the same settings but for sharing (share_lobes, share_neighbours): the
// per-texel fits of one are the other's (sharing runs after them; SurfaceFitOptions::tiles_from).
bool differ_only_in_sharing(const FitSettings& a, const FitSettings& b);
std::vector<std::string> preset_names();

// A method as the command lines and sweeps write it, method[:preset][+normals|+auto][+share][+refine][@family]
// (e.g. "lm", "cider:fast", "cider+normals", "cider:fast+auto", "lm:fast@microfacet"); `preset`
// is empty when not written, the family Lafortune. +auto: each texel's lobes (0 .. the
// preset's) and normal chosen from its samples (FitSettings::select_model). An unknown method,
// preset or family throws cider::Error(source, ...) quoting `text`.
struct MethodChoice {
  Method method = Method::CIDER;
  std::string preset;
  bool normals = false;
  bool select = false;  // +auto (normals is then true: the normal is a candidate)
  bool share = false;   // +share: shared lobes after the per-texel fits (FitSettings::share_lobes)
  bool refine = false;  // +refine: image-space refinement after them (FitSettings::refine)
  Family family = Family::Lafortune;
};
MethodChoice parse_method_choice(const std::string& text, const std::string& source);
// The suffixes a method choice may carry after its preset, with what each does (for
// `cider methods` and docs).
struct MethodSuffix {
  const char* text;
  const char* summary;
};
const std::vector<MethodSuffix>& method_suffixes();

// What a texel's fit can be trusted for (docs/fitting.md). Every status but too_few_samples
// has fitted parameters.
enum class TexelStatus {
  Ok,
  PoorFit,          // residual RMS above kPoorFitRatio x the samples' own RMS: the model explains little
  Underdetermined,  // fewer residuals (3 x samples) than free parameters: they are not pinned down
  TooFewSamples,    // fewer than min_samples: not fitted
  LobeUnobserved,   // a lobe that matters peaks where no sample looked (coverage < kUnseenLobe)
};
inline constexpr double kPoorFitRatio = 0.5;
// A lobe is unobserved when no sample reaches this fraction of its peak, and it matters when
// its peak is at least kLobeMatters x the largest diffuse value rho_d / pi.
inline constexpr double kUnseenLobe = 0.1, kLobeMatters = 0.1;
const char* to_string(TexelStatus s);
TexelStatus parse_texel_status(const std::string& name, const std::string& source);
inline bool has_fit(TexelStatus s) { return s != TexelStatus::TooFewSamples; }
// The RMS of the residuals I - f of p over t's samples and channels, without sample weights.
double unweighted_rms(const Params& p, const TexelData& t);
// The status of a fit with parameters p and residual RMS rms to texel t (`parameters` free).
TexelStatus judge_fit(const Params& p, const TexelData& t, double rms, int parameters);

struct TexelFit {
  uint64_t id = 0;
  TexelStatus status = TexelStatus::Ok;
  size_t samples = 0;
  int lobes = 0;         // the model fitted: its lobes and whether the normal was estimated
  bool normals = false;  // (the settings' model, or with select_model the texel's choice)
  Params params;
  double objective = 0;  // eq. 7 at the result (with sample weights: their weighted sum)
  double rms = 0;        // RMS of the residuals I - f over samples and channels (unweighted)
  opt::RunRecord run;    // evaluations, iterations, seconds, termination, history
};

// A tile's case bases: one per model its texels are fitted with (with select_model, one per
// candidate: a case is a solution in its model's layout).
class CaseBases {
 public:
  explicit CaseBases(size_t capacity) : capacity_(capacity) {}
  opt::CaseBase& of(const ModelSpec& m);

 private:
  size_t capacity_;
  std::vector<std::pair<std::pair<int, bool>, opt::CaseBase>> bases_;
};

// Fits one texel. `base` is the CIDER case base (used and updated when method is CIDER);
// with select_model, each candidate's base in `bases`. The first form takes a fixed model
// (select_model throws).
TexelFit fit_texel(const TexelData& t, const FitSettings& s, opt::CaseBase* base);
TexelFit fit_texel(const TexelData& t, const FitSettings& s, CaseBases& bases);
// The LM starting point from a simple model: rho_d from the darker half of the samples,
// one Phong-like lobe (n = 20) scaled to the brightest residual, further lobes broader.
std::vector<double> lm_initial_guess(const TexelData& t, const ModelSpec& m);

// Fits every texel, tile-parallel. `progress` is called after each tile (done, total).
std::vector<TexelFit> fit_texels(const std::vector<TexelData>& texels, const FitSettings& s,
                                 const std::function<void(size_t, size_t)>& progress = {});

struct SurfaceFitOptions {
  std::string out_dir;
  bool resume = false;   // keep finished tiles of an interrupted run with the same settings
  bool force = false;    // replace a fit of other samples or settings
  bool progress = true;  // stderr progress line when it is a terminal
  // A complete fit folder of the same samples whose settings differ from these at most in
  // sharing: its tiles are copied instead of fitted (sharing runs after the per-texel fits,
  // which it does not change), so `X+share` costs X's fit plus the sharing pass. Anything
  // else in that folder is an error naming it.
  std::string tiles_from = "";
  // Fit only the tiles of this shard (tile t when t mod N = I) into out_dir, beside the other
  // shards' (each process writes only its own tile files and tiles/shard_I_of_N.json, and a
  // shard continues whatever tiles of the same fit are there, as --resume does); a fit run
  // without a shard (with resume) afterwards merges them, fitting any tile still missing.
  Shard shard = {};
};
struct SurfaceFitSummary {
  size_t texels = 0, fitted = 0, too_few = 0, tiles_done_before = 0;
  bool merged = true;  // false for a shard: texels.csv and a complete fit.json are the merge's
  size_t poor_fit = 0, underdetermined = 0, lobe_unobserved = 0;  // of `fitted`
  std::vector<std::string> warnings;         // also in fit.json: most texels unfitted, many poor fits
  // Tiles found damaged (their seal did not match) and fitted again, and why.
  std::vector<std::pair<size_t, std::string>> tiles_redone;
  double seconds = 0;
  uint64_t evaluations = 0;
};
// A fit's identity (fit.json config_hash): its settings (FitSettings::to_json) and the
// samples file's bytes (SamplesFile::content_hash). The evaluation stage checks it.
std::string fit_config_hash(const nlohmann::json& settings, uint64_t samples_hash);

// Whether a path relative to a fit folder is one of the names cider fit writes there: the
// only files --force deletes.
bool is_fit_file(const std::string& relative_path);

// Fits a samples file into out_dir (fit.json, texels.csv, tiles/): see docs/fitting.md.
SurfaceFitSummary fit_samples_file(const std::string& samples_path, const FitSettings& s, const SurfaceFitOptions& o);

// fit.json's format_version (4: texels.csv names each texel's fitted lobes and normal; the
// settings hold model selection's).
constexpr int kFitFormatVersion = 6;

// One CSV row per texel (header from csv_header(K, normals)).
std::string csv_header(const ModelSpec& m);
std::string csv_row(const TexelFit& f, const ModelSpec& m);
// The inverse of csv_row (run.history is not in it); throws cider::Error(where, ...) naming the field.
TexelFit parse_csv_row(const std::string& line, const ModelSpec& m, const std::string& where);

// A finished fit folder read back (the evaluation stage's input): fit.json and one TexelFit
// per texel from texels.csv (run.history is not read; it is in history.csv). Throws
// cider::Error naming the file and line when the fit is missing, unfinished or malformed.
struct SurfaceFit {
  nlohmann::json info;  // fit.json
  ModelSpec model;
  std::vector<TexelFit> texels;  // in texel order
  // Wall time of the fit over every run that made it (a resumed fit adds its earlier runs,
  // one made from another fit's tiles that fit's, a merged one its shards' summed).
  double wall_seconds() const;
};
SurfaceFit read_surface_fit(const std::string& dir);

}  // namespace cider::fit
