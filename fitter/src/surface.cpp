#include "cider/fit/surface.h"

#include <tbb/parallel_for.h>
#include <tbb/global_control.h>
#include <tbb/task_arena.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <optional>
#include <cstring>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <mutex>
#include <numbers>
#include <regex>
#include <sstream>

#include "cider/error.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/progress.h"
#include "cider/fit/grid_starts.h"
#include "cider/fit/model_selection.h"
#include "cider/fit/shared_lobes.h"
#include "cider/rng.h"
#include "family_model.h"

namespace cider::fit {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {
std::vector<double> search_lm(const TexelSearch& c, opt::RunRecord& run);
std::vector<double> search_de(const TexelSearch& c, opt::RunRecord& run);
std::vector<double> search_multistart(const TexelSearch& c, opt::RunRecord& run);
}  // namespace

const std::vector<MethodInfo>& methods() {
  static const std::vector<MethodInfo> registered{
      {Method::LM, "lm", "projected Levenberg-Marquardt from a closed-form start", false, false, false, search_lm},
      {Method::JDE, "jde", "self-adaptive differential evolution (Brest et al. 2006)", true, false, true, search_de},
      {Method::CIDER, "cider", "jDE with cases of earlier texels injected into the population", true, true, true,
       search_de},
      {Method::MultiStartLM, "mslm", "LM from the best points of an exponent grid and of earlier texels' cases", false,
       true, true, search_multistart},
  };
  return registered;
}

const MethodInfo& method_info(Method m) {
  for (const MethodInfo& info : methods())
    if (info.method == m) return info;
  throw Error("fit", "method " + std::to_string(int(m)) + " is not registered");
}

std::vector<std::string> method_names() {
  std::vector<std::string> out;
  for (const MethodInfo& m : methods()) out.push_back(m.name);
  return out;
}

std::string name_list(const std::vector<std::string>& names) {
  std::string out;
  for (size_t i = 0; i < names.size(); ++i)
    out += (i == 0 ? "" : i + 1 == names.size() ? " or " : ", ") + names[i];
  return out;
}

Method parse_method(const std::string& name) {
  for (const MethodInfo& m : methods())
    if (name == m.name) return m.method;
  throw Error("--method", "unknown method \"" + name + "\" (expected " + name_list(method_names()) + ")");
}
const char* to_string(Method m) { return method_info(m).name; }
const char* to_string(TexelStatus s) {
  switch (s) {
    case TexelStatus::Ok: return "ok";
    case TexelStatus::PoorFit: return "poor_fit";
    case TexelStatus::Underdetermined: return "underdetermined";
    case TexelStatus::TooFewSamples: return "too_few_samples";
    case TexelStatus::LobeUnobserved: return "lobe_unobserved";
  }
  return "?";
}

TexelStatus parse_texel_status(const std::string& name, const std::string& source) {
  std::vector<std::string> names;
  for (TexelStatus s : {TexelStatus::Ok, TexelStatus::PoorFit, TexelStatus::Underdetermined, TexelStatus::LobeUnobserved,
                        TexelStatus::TooFewSamples}) {
    if (name == to_string(s)) return s;
    names.push_back(to_string(s));
  }
  throw Error(source, "unknown status \"" + name + "\" (expected " + name_list(names) + ")");
}

Precision parse_precision(const std::string& name, const std::string& source) {
  if (name == "float") return Precision::Float;
  if (name == "double") return Precision::Double;
  throw Error(source, "unknown precision \"" + name + "\" (expected float or double)");
}
const char* to_string(Precision p) { return p == Precision::Float ? "float" : "double"; }

std::vector<std::string> preset_names() { return {"paper-ceramic", "paper-plastic", "fast"}; }

const std::vector<MethodSuffix>& method_suffixes() {
  static const std::vector<MethodSuffix> registered{
      {"+normals", "co-estimate each texel's normal (2 more parameters)"},
      {"+auto", "choose per texel 0 .. the preset's lobes and whether to estimate the normal, by cross-validation over "
                "its samples"},
      {"+share", "give a texel's unseen lobe the shape seen by texels near in rho_d whose lobes predict its samples, then refit the rest"},
      {"+refine", "then refine the texel maps against the pixels the samples read, each pixel a quadrature of its box "
                  "shaded as the evaluation shades the maps (image-space refinement)"},
      {"@family", "fit that reflectance family (default lafortune)"},
  };
  return registered;
}

MethodChoice parse_method_choice(const std::string& text, const std::string& source) {
  MethodChoice m;
  std::string s = text;
  const size_t at = s.find('@');
  if (at != std::string::npos) {
    m.family = parse_family(s.substr(at + 1), source + ": \"" + text + "\"");
    s.resize(at);
  }
  auto take_suffix = [&](const std::string& suffix) {
    if (s.size() <= suffix.size() || s.compare(s.size() - suffix.size(), suffix.size(), suffix) != 0) return false;
    s.resize(s.size() - suffix.size());
    return true;
  };
  m.refine = take_suffix("+refine");
  m.share = take_suffix("+share");
  m.select = take_suffix("+auto");
  if (m.select && s.ends_with("+normals"))
    throw Error(source, "\"" + text + "\": +auto already chooses whether to estimate the normal (drop +normals)");
  m.normals = m.select || take_suffix("+normals");
  const size_t colon = s.find(':');
  if (colon != std::string::npos) m.preset = s.substr(colon + 1);
  try {
    m.method = parse_method(s.substr(0, colon));
  } catch (const Error&) {
    throw Error(source, "\"" + text + "\": expected method[:preset][+normals|+auto][+share][+refine][@family] with method " +
                            name_list(method_names()));
  }
  if (!m.preset.empty()) {
    const auto names = preset_names();
    if (std::find(names.begin(), names.end(), m.preset) == names.end())
      throw Error(source, "\"" + text + "\": unknown preset \"" + m.preset + "\" (expected " + name_list(names) + ")");
  }
  return m;
}

FitSettings preset(const std::string& name, Method method) {
  const bool de = method_info(method).population_based;
  FitSettings s;
  s.method = method;
  s.preset = name;
  if (name == "paper-ceramic" || name == "paper-plastic") {
    bool ceramic = name == "paper-ceramic";
    s.jde.population = ceramic ? 120 : 70;
    s.jde.max_generations = ceramic ? 2000 : 1000;
    s.jde.stall_generations = 200;
    s.model.lobes = method == Method::LM ? 1 : (ceramic ? 2 : 1);  // the paper ran LM with 1 lobe
    s.lm.max_iterations = 2000;
    s.case_capacity = 40;
    s.case_inject = 20;
    // No polish follows the paper's DE, so its selection keeps double precision: with float,
    // noise-free fits end at the float objective's floor (BRDF error ~1e-5, docs/fitting.md).
    s.de_objective = Precision::Double;
  } else if (name == "fast") {
    s.model.lobes = 2;
    s.model.project_diffuse = de;
    s.jde.population = 60;
    s.jde.max_generations = 1000;
    s.jde.stall_generations = 100;
    s.lm.max_iterations = 2000;
    s.case_capacity = 40;
    s.case_inject = 6;  // 10%: injecting more made fits stop at the injected case (docs/fitting.md)
    s.polish = de;
    s.polish_every = de ? 50 : 0;  // the memetic stop (docs/fitting.md)
    s.polish_patience = 5;
    s.sample_weights.mode = SampleWeighting::Sigma;  // docs/fitting.md, "Sample weights"
  } else {
    throw Error("--preset", "unknown preset \"" + name + "\" (expected " + name_list(preset_names()) + ")");
  }
  s.jde.record_history = true;
  return s;
}

FitSettings without_refine(const FitSettings& s) {
  FitSettings b = s;
  b.refine = {};
  return b;
}

bool differ_only_in_sharing(const FitSettings& a, const FitSettings& b) {
  FitSettings x = a, y = b;
  x.share_lobes = y.share_lobes = false;
  x.share_neighbours = y.share_neighbours = 0;
  return x.to_json() == y.to_json();
}

json FitSettings::to_json() const {
  json j = {{"method", to_string(method)},
          {"preset", preset},
          {"model", {{"family", cider::to_string(model.family)}, {"lobes", model.lobes}, {"normals", model.normals},
                     {"project_diffuse", model.project_diffuse}, {"peak_bound", model.peak_bound}}},
          {"selection",
           {{"enabled", select_model}, {"folds", selection_folds}, {"margin", selection_margin},
            {"normal_z", selection_normal_z}, {"lm_iterations", selection_lm_iterations}}},
          {"sharing", {{"enabled", share_lobes}, {"neighbours", share_neighbours}}},
          {"bounds",
           {{"rho", {bounds.rho_lo, bounds.rho_hi}}, {"C", {bounds.c_lo, bounds.c_hi}}, {"n", {bounds.n_lo, bounds.n_hi}},
            {"F0", {bounds.f0_lo, bounds.f0_hi}}, {"alpha", {bounds.alpha_lo, bounds.alpha_hi}},
            {"normal_max_deg", bounds.normal_max_deg}}},
          {"jde",
           {{"population", jde.population}, {"max_generations", jde.max_generations},
            {"stall_generations", jde.stall_generations}, {"tau1", jde.tau1}, {"tau2", jde.tau2},
            {"F_l", jde.f_lower}, {"F_u", jde.f_upper}, {"F_init", jde.f_init}, {"CR_init", jde.cr_init}}},
          {"lm", {{"max_iterations", lm.max_iterations}, {"ftol", lm.ftol}, {"xtol", lm.xtol}, {"gtol", lm.gtol}}},
          {"case_base", {{"capacity", case_capacity}, {"inject", case_inject}, {"descriptor", "mean observed RGB reflectance"}}},
          {"multistart",
           {{"grid_starts", multistart.grid_starts}, {"case_starts", multistart.case_starts},
            {"first_iterations", multistart.first_iterations}, {"case_tie", multistart.case_tie},
            {"unseen_lobe_tie", multistart.unseen_lobe_tie}}},
          {"polish", polish},
          {"polish_every", polish_every},
          {"polish_patience", polish_patience},
          {"de_objective", to_string(de_objective)},
          {"sample_weights", {{"mode", to_string(sample_weights.mode)}, {"relative", sample_weights.relative}}},
          {"min_samples", min_samples},
          {"tile_texels", tile_texels},
          {"seed", seed}};
  // Written only when on, so that a fit without it keeps its settings (and config hash).
  if (refine.enabled)
    j["refine"] = {{"iterations", refine.iterations}, {"quadrature", refine.quadrature},
                   {"relaxation", refine.relaxation}, {"lm_iterations", refine.lm_iterations},
                   {"pixel_sweeps", refine.pixel_sweeps}, {"pixel_lm_iterations", refine.pixel_lm_iterations},
                   {"joint_iterations", refine.joint_iterations}, {"check_views", refine.check_views}};
  if (refine.enabled && !refine.start_from.empty()) j["refine"]["start_from"] = refine.start_from;
  return j;
}

FitSettings FitSettings::from_json(const json& j, const std::string& source) {
  FitSettings s;
  std::string de_objective, weights;
  const char* field = "";
  try {
    auto get = [&](const json& o, const char* key) -> const json& {
      field = key;
      return o.at(key);
    };
    s.method = parse_method(get(j, "method").get<std::string>());
    s.preset = get(j, "preset").get<std::string>();
    const json& m = get(j, "model");
    s.model.family = parse_family(get(m, "family").get<std::string>(), source + ": settings.model.family");
    s.model.lobes = get(m, "lobes").get<int>();
    s.model.normals = get(m, "normals").get<bool>();
    s.model.project_diffuse = get(m, "project_diffuse").get<bool>();
    s.model.peak_bound = get(m, "peak_bound").get<bool>();
    const json& sel = get(j, "selection");
    s.select_model = get(sel, "enabled").get<bool>();
    s.selection_folds = get(sel, "folds").get<int>();
    s.selection_margin = get(sel, "margin").get<double>();
    s.selection_normal_z = get(sel, "normal_z").get<double>();
    s.selection_lm_iterations = get(sel, "lm_iterations").get<int>();
    const json& sh = get(j, "sharing");
    s.share_lobes = get(sh, "enabled").get<bool>();
    s.share_neighbours = get(sh, "neighbours").get<int>();
    const json& b = get(j, "bounds");
    s.bounds.rho_lo = get(b, "rho").at(0).get<double>();
    s.bounds.rho_hi = b["rho"].at(1).get<double>();
    s.bounds.c_lo = get(b, "C").at(0).get<double>();
    s.bounds.c_hi = b["C"].at(1).get<double>();
    s.bounds.n_lo = get(b, "n").at(0).get<double>();
    s.bounds.n_hi = b["n"].at(1).get<double>();
    s.bounds.f0_lo = get(b, "F0").at(0).get<double>();
    s.bounds.f0_hi = b["F0"].at(1).get<double>();
    s.bounds.alpha_lo = get(b, "alpha").at(0).get<double>();
    s.bounds.alpha_hi = b["alpha"].at(1).get<double>();
    s.bounds.normal_max_deg = get(b, "normal_max_deg").get<double>();
    const json& d = get(j, "jde");
    s.jde.population = get(d, "population").get<int>();
    s.jde.max_generations = get(d, "max_generations").get<int>();
    s.jde.stall_generations = get(d, "stall_generations").get<int>();
    s.jde.tau1 = get(d, "tau1").get<double>();
    s.jde.tau2 = get(d, "tau2").get<double>();
    s.jde.f_lower = get(d, "F_l").get<double>();
    s.jde.f_upper = get(d, "F_u").get<double>();
    s.jde.f_init = get(d, "F_init").get<double>();
    s.jde.cr_init = get(d, "CR_init").get<double>();
    s.jde.record_history = true;
    const json& l = get(j, "lm");
    s.lm.max_iterations = get(l, "max_iterations").get<int>();
    s.lm.ftol = get(l, "ftol").get<double>();
    s.lm.xtol = get(l, "xtol").get<double>();
    s.lm.gtol = get(l, "gtol").get<double>();
    const json& c = get(j, "case_base");
    s.case_capacity = get(c, "capacity").get<int>();
    s.case_inject = get(c, "inject").get<int>();
    const json& msj = get(j, "multistart");
    s.multistart.grid_starts = get(msj, "grid_starts").get<int>();
    s.multistart.case_starts = get(msj, "case_starts").get<int>();
    s.multistart.first_iterations = get(msj, "first_iterations").get<int>();
    s.multistart.case_tie = get(msj, "case_tie").get<double>();
    s.multistart.unseen_lobe_tie = get(msj, "unseen_lobe_tie").get<double>();
    s.polish = get(j, "polish").get<bool>();
    s.polish_every = get(j, "polish_every").get<int>();
    s.polish_patience = get(j, "polish_patience").get<int>();
    de_objective = get(j, "de_objective").get<std::string>();
    const json& w = get(j, "sample_weights");
    weights = get(w, "mode").get<std::string>();
    s.sample_weights.relative = get(w, "relative").get<double>();
    s.min_samples = get(j, "min_samples").get<int>();
    s.tile_texels = get(j, "tile_texels").get<int>();
    s.seed = get(j, "seed").get<uint64_t>();
    if (j.contains("refine")) {
      const json& r = get(j, "refine");
      s.refine.enabled = true;
      s.refine.iterations = get(r, "iterations").get<int>();
      s.refine.quadrature = get(r, "quadrature").get<int>();
      s.refine.relaxation = get(r, "relaxation").get<double>();
      s.refine.lm_iterations = get(r, "lm_iterations").get<int>();
      s.refine.pixel_sweeps = get(r, "pixel_sweeps").get<int>();
      s.refine.pixel_lm_iterations = get(r, "pixel_lm_iterations").get<int>();
      s.refine.joint_iterations = get(r, "joint_iterations").get<int>();
      s.refine.check_views = get(r, "check_views").get<int>();
      if (r.contains("start_from")) {
        if (!r["start_from"].is_string()) throw Error(source, "refine.start_from must be a string (a fit's config_hash)");
        s.refine.start_from = r["start_from"].get<std::string>();
      }
    }
  } catch (const json::exception& e) {
    throw Error(source, std::string("settings.") + field + ": " + e.what());
  } catch (const Error& e) {
    throw Error(source, std::string("settings.method: ") + e.what());
  }
  s.de_objective = parse_precision(de_objective, source + ": settings.de_objective");
  s.sample_weights.mode = parse_sample_weighting(weights, source + ": settings.sample_weights.mode");
  s.validate(source);
  return s;
}

void FitSettings::validate(const std::string& source) const {
  if (model.lobes < 1 || model.lobes > 2) throw Error(source, "lobes must be 1 or 2");
  family_model(model.family).validate(model, source);
  if (!method_info(method).population_based && model.project_diffuse)
    throw Error(source, std::string(to_string(method)) + " fits the full model (no projected rho_d)");
  bounds.validate(source);
  jde.validate(source);
  lm.validate(source);
  if (case_capacity < 0 || case_inject < 0 || case_inject > jde.population)
    throw Error(source, "case base: capacity >= 0 and 0 <= inject <= population");
  if (multistart.grid_starts < 0 || multistart.case_starts < 0 || multistart.grid_starts + multistart.case_starts < 1 ||
      multistart.first_iterations < 1 || !(multistart.case_tie >= 0 && multistart.case_tie < 1) ||
      !(multistart.unseen_lobe_tie >= 0 && multistart.unseen_lobe_tie < 1))
    throw Error(source,
                "multistart: grid_starts and case_starts >= 0, at least one start, first_iterations >= 1, case_tie and "
                "unseen_lobe_tie in [0, 1)");
  if (min_samples < 1) throw Error(source, "min_samples must be >= 1");
  if (polish_every < 0 || polish_patience < 1) throw Error(source, "polish_every must be >= 0 and polish_patience >= 1");
  if (tile_texels < 1) throw Error(source, "tile_texels must be >= 1");
  sample_weights.validate(source);
  if (refine.enabled) {
    if (model.family != Family::Lafortune)
      throw Error(source, "refine: the refinement blends Lafortune texels (as the evaluation does): not for the " +
                              std::string(cider::to_string(model.family)) + " family");
    if (refine.iterations < 0 || refine.iterations > 1000) throw Error(source, "refine.iterations must be in [0, 1000]");
    if (refine.pixel_sweeps < 0 || refine.pixel_sweeps > 1000) throw Error(source, "refine.pixel_sweeps must be in [0, 1000]");
    if (refine.joint_iterations < 0 || refine.joint_iterations > 1000)
      throw Error(source, "refine.joint_iterations must be in [0, 1000]");
    if (refine.iterations + refine.pixel_sweeps + refine.joint_iterations < 1)
      throw Error(source, "refine: iterations + pixel_sweeps + joint_iterations must be at least 1 (a refinement of no step)");
    if (refine.pixel_lm_iterations < 1) throw Error(source, "refine.pixel_lm_iterations must be >= 1");
    if (refine.quadrature < 0 || refine.quadrature > 8) throw Error(source, "refine.quadrature must be in [0, 8] (0: the capture's own camera rays, an oracle)");
    if (!(refine.relaxation > 0 && refine.relaxation <= 2)) throw Error(source, "refine.relaxation must be in (0, 2]");
    if (refine.lm_iterations < 1) throw Error(source, "refine.lm_iterations must be >= 1");
    if (refine.check_views < 0 || refine.check_views == 1)
      throw Error(source, "refine.check_views must be 0 (none) or >= 2 (every check_views-th view checks)");
  }
  if (share_lobes) {
    if (model.family != Family::Lafortune)
      throw Error(source, "shared lobes are Lafortune lobes: not for the " + std::string(cider::to_string(model.family)) +
                              " family");
    if (share_neighbours < 1) throw Error(source, "sharing neighbours must be >= 1");
  }
  if (select_model) {
    if (model.family != Family::Lafortune)
      throw Error(source, "model selection chooses among Lafortune models (0, 1, 2 lobes): not for the " +
                              std::string(cider::to_string(model.family)) + " family");
    if (selection_folds < 2 || selection_folds > 20) throw Error(source, "selection folds must be in [2, 20]");
    if (!(selection_margin >= 0 && selection_margin < 1)) throw Error(source, "selection margin must be in [0, 1)");
    if (!(selection_normal_z >= 0 && selection_normal_z <= 10)) throw Error(source, "selection normal_z must be in [0, 10]");
    if (selection_lm_iterations < 1) throw Error(source, "selection lm_iterations must be >= 1");
  }
}

std::vector<double> lm_initial_guess(const TexelData& t, const ModelSpec& m) {
  ModelSpec full = m;
  full.project_diffuse = false;
  Params p;
  const std::vector<double>* ch[3] = {&t.r, &t.g, &t.b};
  for (int c = 0; c < 3; ++c) {
    std::vector<double> v(*ch[c]);
    size_t q = v.size() / 5;  // 20th percentile: samples without highlight
    if (!v.empty()) std::nth_element(v.begin(), v.begin() + q, v.end());
    p.rho_d[c] = v.empty() ? 0.0 : std::clamp(v[q] * std::numbers::pi, 0.0, 1.0);
  }
  family_model(m.family).initial_guess(t, m, p);
  std::vector<double> x(full.dim());
  pack(full, p, x.data());
  return x;
}

// The RMS of the residuals I - f over the samples and channels, without sample weights.
double unweighted_rms(const Params& p, const TexelData& t) {
  double ss = 0;
  for (size_t j = 0; j < t.size(); ++j) {
    const double wi[3] = {t.wix[j], t.wiy[j], t.wiz[j]}, wo[3] = {t.wox[j], t.woy[j], t.woz[j]};
    const auto f = predict_sample(p, wi, wo);
    const double d[3] = {t.r[j] - f[0], t.g[j] - f[1], t.b[j] - f[2]};
    ss += d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
  }
  return t.size() ? std::sqrt(ss / double(3 * t.size())) : 0.0;
}

TexelStatus judge_fit(const Params& p, const TexelData& t, double rms, int parameters) {
  const int m = 3 * int(t.size());
  if (m < parameters) return TexelStatus::Underdetermined;
  double data_ss = 0;
  for (size_t j = 0; j < t.size(); ++j) data_ss += t.r[j] * t.r[j] + t.g[j] * t.g[j] + t.b[j] * t.b[j];
  // A residual at round-off (1e-12 1/sr, far below any sensor's noise) is a fit, even of an
  // all-black texel whose own RMS is 0.
  if (rms > kPoorFitRatio * std::sqrt(data_ss / double(m)) && rms > 1e-12) return TexelStatus::PoorFit;
  const std::vector<double> seen = lobe_coverage(p, t);
  const double diffuse = std::max({p.rho_d[0], p.rho_d[1], p.rho_d[2]}) / std::numbers::pi;
  for (int k = 0; k < p.lobe_count; ++k) {
    const double peak = Lafortune::lobe_peak(p.lobes[k]);
    if (seen[size_t(k)] < kUnseenLobe && peak >= kLobeMatters * diffuse && peak > 1e-9) return TexelStatus::LobeUnobserved;
  }
  return TexelStatus::Ok;
}

// What a method's search is given: the texel and its settings, the full-layout objective
// (rho_d, lobes, normal offset) with its box and residuals, and the texel's case base and
// descriptor (methods with MethodInfo::case_base).
struct TexelSearch {
  const TexelData& t;
  const FitSettings& s;
  uint64_t seed;
  const ModelSpec& full;
  const opt::BoxBounds& full_box;
  const Objective& full_obj;
  opt::CaseBase* base;
  const std::vector<double>& descriptor;
  // Points to start from besides the method's own (full layout): with model selection, the
  // simpler candidates' fits embedded in this model. LM and multi-start LM start from them;
  // jDE and CIDER do not (search_de).
  const std::vector<std::vector<double>>& starts;

  // The full objective's residuals r = I - f (3 per sample), for LM.
  opt::Residuals residuals() const {
    return [this](const double* x, double* r, double* J) { full_obj.residuals(x, r, J); };
  }
  int residual_count() const { return 3 * int(t.size()); }
};

namespace {

// LM from the closed-form start (lm_initial_guess), on the full model.
std::vector<double> search_lm(const TexelSearch& c, opt::RunRecord& run) {
  run = opt::levenberg_marquardt(c.residuals(), c.residual_count(), c.full_box, lm_initial_guess(c.t, c.full), c.s.lm);
  uint64_t evaluations = run.evaluations;  // the best of the runs, every run counted
  for (const std::vector<double>& start : c.starts) {
    opt::RunRecord other = opt::levenberg_marquardt(c.residuals(), c.residual_count(), c.full_box, start, c.s.lm);
    evaluations += other.evaluations;
    if (other.best < run.best) run = std::move(other);
  }
  run.evaluations = evaluations;
  return run.x;
}

// jDE on the search layout (rho_d projected out with project_diffuse), with the case base's
// nearest cases injected when there is one; the memetic stop and the final LM polish as set.
std::vector<double> search_de(const TexelSearch& c, opt::RunRecord& run) {
  const FitSettings& s = c.s;
  Objective obj(c.t, s.model);
  opt::BoxBounds box;
  s.bounds.lower_upper(s.model, box.lo, box.hi);
  std::vector<std::vector<double>> injected;
  if (c.base)
    for (const opt::Case* k : c.base->nearest(c.descriptor, size_t(s.case_inject))) injected.push_back(k->solution);
  // c.starts are not injected: a start better than anything the random population holds
  // stays the best for generations, so DE's stall rule ends the search in that start's basin
  // (model selection keeps the better of the search and the LM screen instead).
  // A DE point in the full parameter vector (closed-form rho_d when projected); `e`, if
  // given, receives the point's objective (double).
  auto to_full = [&](const double* x, double* e = nullptr) {
    Params p = unpack(s.model, x);
    if (s.model.project_diffuse || e) {
      const double v = obj.value(x, s.model.project_diffuse ? &p.rho_d.x : nullptr);
      if (e) *e = v;
    }
    std::vector<double> xf(c.full.dim());
    pack(c.full, p, xf.data());
    return xf;
  };
  // Memetic stop: the best polish so far, and whether the latest one improved on it.
  opt::RunRecord best_polish;
  best_polish.best = std::numeric_limits<double>::infinity();
  uint64_t polish_evals = 0;
  int stale = 0;
  // The checkpoints' polish only has to find the basin's floor roughly; the final polish
  // (full settings) finishes from the best point found.
  opt::LmSettings checkpoint_lm = s.lm;
  checkpoint_lm.max_iterations = std::min(s.lm.max_iterations, 50);
  opt::GenerationCheck check;
  if (s.polish_every > 0)
    check = [&](int generation, const double* best_x, double) {
      if (generation % s.polish_every) return true;
      opt::RunRecord pol = opt::levenberg_marquardt(c.residuals(), c.residual_count(), c.full_box, to_full(best_x), checkpoint_lm);
      polish_evals += pol.evaluations;
      const bool significant = !std::isfinite(best_polish.best) || pol.best < best_polish.best * (1 - 1e-6);
      if (pol.best < best_polish.best) best_polish = std::move(pol);
      stale = significant ? 0 : stale + 1;
      return stale < s.polish_patience;
    };
  if (s.de_objective == Precision::Float)
    run = opt::jde([&](const double* x) { return obj.value_f32(x); }, box, s.jde, c.seed, injected, nullptr, check);
  else
    run = opt::jde([&](const double* x) { return obj.value(x); }, box, s.jde, c.seed, injected, nullptr, check);
  if (run.termination == opt::Termination::StoppedByCheck)
    run.message = "LM polish of the best stopped improving (polish_patience)";
  // The best individual in the full layout, with its objective in double (what the run
  // reports; DE selected by `de_objective`).
  std::vector<double> x_full = to_full(run.x.data(), &run.best);
  const double e_de = c.full_obj.value(x_full.data());
  run.evaluations += polish_evals;
  // The final polish from the best point so far (a checkpoint's polish or DE's best).
  if (s.polish) {
    const bool from_checkpoint = best_polish.best < e_de;
    opt::RunRecord pol = opt::levenberg_marquardt(c.residuals(), c.residual_count(), c.full_box,
                                                  from_checkpoint ? best_polish.x : x_full, s.lm);
    run.evaluations += pol.evaluations;
    if (pol.best < best_polish.best) best_polish = std::move(pol);
  }
  if (best_polish.best < e_de) {
    x_full = best_polish.x;
    run.message += "; then LM polish: " + best_polish.message;
  }
  if (s.polish || s.polish_every > 0) run.history.push_back({run.evaluations, std::min(best_polish.best, run.best)});
  return x_full;
}

// Multi-start LM (docs/fitting.md, "mslm"): LM from the best points of the exponent grid
// (Lafortune; the closed-form start for other families), from the given starts and from the
// case base's best-screened cases, each for at most first_iterations. A case's run within
// case_tie of the best wins (the samples cannot tell them apart; the neighbour's lobes are the
// better guess where they did not look); the chosen run continues with the full settings.
std::vector<double> search_multistart(const TexelSearch& c, opt::RunRecord& run) {
  const FitSettings::MultiStart& ms = c.s.multistart;
  uint64_t evaluations = 0;
  std::vector<std::vector<double>> lm_from;
  if (c.full.family == Family::Lafortune) {
    for (const GridStart& g : phong_grid_starts(c.t, c.full, c.s.bounds, size_t(ms.grid_starts))) {
      std::vector<double> x(size_t(c.full.dim()));
      pack(c.full, g.params, x.data());
      lm_from.push_back(std::move(x));
    }
  } else {
    lm_from.push_back(lm_initial_guess(c.t, c.full));
  }
  for (const std::vector<double>& st : c.starts) lm_from.push_back(st);
  const size_t first_case = lm_from.size();
  if (c.base && ms.case_starts > 0) {
    // Screened by their (float) objective on this texel's samples with rho_d in closed form.
    ModelSpec proj = c.full;
    proj.project_diffuse = true;
    const Objective screen(c.t, proj);
    std::vector<std::pair<double, std::vector<double>>> cases;
    std::vector<double> xs(size_t(proj.dim()));
    for (const opt::Case* k : c.base->nearest(c.descriptor, size_t(c.s.case_inject))) {
      Params p = unpack(c.full, k->solution.data());
      pack(proj, p, xs.data());
      double rho[3];
      const double e = screen.value_f32(xs.data(), rho);
      ++evaluations;
      p.rho_d = Vec3(rho[0], rho[1], rho[2]);
      std::vector<double> x(size_t(c.full.dim()));
      pack(c.full, p, x.data());
      cases.push_back({std::isfinite(e) ? e : std::numeric_limits<double>::infinity(), std::move(x)});
    }
    std::stable_sort(cases.begin(), cases.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    for (size_t i = 0; i < size_t(ms.case_starts) && i < cases.size(); ++i) lm_from.push_back(std::move(cases[i].second));
  }
  opt::LmSettings first = c.s.lm;
  first.max_iterations = std::min(first.max_iterations, ms.first_iterations);
  std::vector<opt::RunRecord> runs;
  for (const std::vector<double>& x : lm_from) {
    runs.push_back(opt::levenberg_marquardt(c.residuals(), c.residual_count(), c.full_box, x, first));
    evaluations += runs.back().evaluations;
  }
  size_t chosen = 0;
  for (size_t i = 1; i < runs.size(); ++i)
    if (runs[i].best < runs[chosen].best) chosen = i;
  for (size_t i = first_case; i < runs.size(); ++i)
    if (runs[i].best <= runs[chosen].best * (1 + ms.case_tie)) {
      chosen = i;
      break;
    }
  const bool from_case = chosen >= first_case;
  run = std::move(runs[chosen]);
  if (run.termination == opt::Termination::MaxIterations && first.max_iterations < c.s.lm.max_iterations) {
    opt::RunRecord r = opt::levenberg_marquardt(c.residuals(), c.residual_count(), c.full_box, run.x, c.s.lm);
    evaluations += r.evaluations;
    if (r.best <= run.best) run = std::move(r);
  }
  // A lobe no sample saw (coverage below kUnseenLobe) is dropped where the samples do not
  // need it: its shape there is whatever the start left, and it shines into other views.
  bool dropped = false;
  if (c.full.family == Family::Lafortune) {
    Params p = unpack(c.full, run.x.data());
    const std::vector<double> seen = lobe_coverage(p, c.t);
    bool any = false;
    for (int k = 0; k < p.lobe_count; ++k)
      if (seen[size_t(k)] < kUnseenLobe) {
        p.lobes[k] = {0, 0, 0, 1};
        any = true;
      }
    if (any) {
      std::vector<double> x(size_t(c.full.dim()));
      pack(c.full, p, x.data());
      opt::RunRecord r = opt::levenberg_marquardt(c.residuals(), c.residual_count(), c.full_box, x, first);
      evaluations += r.evaluations;
      if (r.best <= run.best * (1 + ms.unseen_lobe_tie)) {
        run = std::move(r);
        dropped = true;
      }
    }
  }
  run.evaluations = evaluations;
  run.message = "best of " + std::to_string(runs.size()) + " LM starts (" + (from_case ? "a case's" : "the grid's") +
                (dropped ? "; an unseen lobe dropped" : "") + "); " + run.message;
  return run.x;
}

}  // namespace

namespace {
// One texel with the settings' model; `starts` as TexelSearch's.
TexelFit fit_model(const TexelData& t, const FitSettings& s, opt::CaseBase* base,
                   const std::vector<std::vector<double>>& starts) {
  auto t0 = std::chrono::steady_clock::now();
  TexelFit out;
  out.id = t.id;
  out.samples = t.size();
  out.lobes = s.model.lobes;
  out.normals = s.model.normals;
  {  // no fit yet: the family's default parameters (what a texel without a fit reports)
    std::vector<double> x(size_t(s.model.dim()));
    pack(s.model, Params{}, x.data());
    out.params = unpack(s.model, x.data());
  }
  if (int(t.size()) < s.min_samples) {
    out.status = TexelStatus::TooFewSamples;
    out.run.message = "too few samples (" + std::to_string(t.size()) + " < min_samples " + std::to_string(s.min_samples) + ")";
    return out;
  }
  const MethodInfo& method = method_info(s.method);
  if (!method.case_base) base = nullptr;
  ModelSpec full = s.model;
  full.project_diffuse = false;
  opt::BoxBounds full_box;
  s.bounds.lower_upper(full, full_box.lo, full_box.hi);
  const Objective full_obj(t, full);
  std::vector<double> desc(3);  // the case descriptor: the texel's mean colour
  t.mean_rgb(desc.data());
  const TexelSearch search{t, s, hash_ids({s.seed, t.id}), full, full_box, full_obj, base, desc, starts};
  const std::vector<double> x_full = method.search(search, out.run);
  out.params = unpack(full, x_full.data());
  out.objective = full_obj.value(x_full.data());
  // The case base keeps the texel's final solution (polished, if that was better), in the
  // search's layout.
  if (base) {
    std::vector<double> x(s.model.dim());
    pack(s.model, out.params, x.data());
    base->store(desc, x, out.objective);
  }
  out.run.best = out.objective;
  out.rms = t.weight.empty() ? std::sqrt(out.objective / double(search.residual_count())) : unweighted_rms(out.params, t);
  out.status = judge_fit(out.params, t, out.rms, full.dim());
  out.run.seconds = seconds_since(t0);
  return out;
}

// The texel weighted as the settings say: t itself where its weights already are none, else
// a copy in `store` with the weights set (throws where sigma weights meet a texel without sigmas).
const TexelData& weighted(const TexelData& t, const FitSettings& s, TexelData& store) {
  if (s.sample_weights.mode == SampleWeighting::None && t.weight.empty()) return t;
  store = t;
  set_sample_weights(store, s.sample_weights, "fit: texel " + std::to_string(t.id));
  return store;
}
}  // namespace

TexelFit fit_texel(const TexelData& t_in, const FitSettings& s, opt::CaseBase* base) {
  if (s.select_model) throw Error("fit", "model selection keeps a case base per candidate model: pass CaseBases");
  TexelData store;
  return fit_model(weighted(t_in, s, store), s, base, {});
}

opt::CaseBase& CaseBases::of(const ModelSpec& m) {
  const std::pair<int, bool> key{m.lobes, m.normals};
  for (auto& [k, base] : bases_)
    if (k == key) return base;
  bases_.emplace_back(key, opt::CaseBase(capacity_));
  return bases_.back().second;
}

namespace {
// A simpler model's parameters as a point of model m (full layout): its rho_d, lobes and
// normal, and for the lobes it lacks the LM start's.
std::vector<double> embed(const TexelData& t, const ModelSpec& m, const Params& simpler) {
  std::vector<double> x = lm_initial_guess(t, m);
  Params p = unpack(m, x.data());
  p.rho_d = simpler.rho_d;
  for (int k = 0; k < simpler.lobe_count && k < p.lobe_count; ++k) p.lobes[k] = simpler.lobes[k];
  if (m.normals) {
    p.normal_a = simpler.normal_a;
    p.normal_b = simpler.normal_b;
  }
  pack(m, p, x.data());
  return x;
}

// The settings with LM as the method (the full model: LM does not project rho_d or polish).
FitSettings with_lm(FitSettings s) {
  s.method = Method::LM;
  s.model.project_diffuse = false;
  s.polish = false;
  s.polish_every = 0;
  return s;
}

// The settings of one candidate of model selection: the model with `lobes` lobes and the
// normal or not. A Lambertian candidate (0 lobes) is linear in rho_d (and nearly so in the
// normal offset): LM from the closed-form start, whatever the method.
FitSettings candidate_settings(const FitSettings& s, int lobes, bool normals) {
  FitSettings c = s;
  c.select_model = false;
  c.model.lobes = lobes;
  c.model.normals = normals;
  return lobes == 0 ? with_lm(c) : c;
}
}  // namespace

TexelFit fit_texel(const TexelData& t_in, const FitSettings& s, CaseBases& bases) {
  TexelData store;
  const TexelData& t = weighted(t_in, s, store);
  if (!s.select_model) return fit_model(t, s, &bases.of(s.model), {});
  const auto t0 = std::chrono::steady_clock::now();
  if (int(t.size()) < s.min_samples) return fit_model(t, candidate_settings(s, s.model.lobes, s.model.normals), nullptr, {});
  const SampleFolds folds = SampleFolds::make(t, s.selection_folds, hash_ids({s.seed, t.id, 0x5e1ec7ull}));
  // Folds of whole views, made the first time a normal candidate needs them.
  std::optional<SampleFolds> view_folds;
  auto views = [&]() -> const SampleFolds& {
    if (!view_folds) view_folds = SampleFolds::by_view(t, s.selection_folds, hash_ids({s.seed, t.id, 0x71e3ull}));
    return *view_folds;
  };
  // A candidate's model in the full layout (rho_d not projected), as held_out_losses takes it.
  auto full_model = [&](int lobes, bool normals) {
    ModelSpec m = candidate_settings(s, lobes, normals).model;
    m.project_diffuse = false;
    return m;
  };
  opt::LmSettings fold_lm = s.lm;
  fold_lm.max_iterations = s.selection_lm_iterations;
  // The ladder, cheapest first: per lobe count the model without the normal, then with it;
  // a richer candidate is kept only when it predicts the held-out samples better, and more
  // lobes are tried only while a lobe count improved on the one before or the choice is a
  // poor fit. Each candidate also starts from the fits of those before it (a simpler fit is
  // a point of the richer model).
  TexelFit chosen;
  std::vector<double> chosen_losses, chosen_view_losses;  // the latter computed when needed
  std::vector<Params> earlier;
  bool have = false;
  // Near a crease the samples see two normals: no normal candidate (kCreaseDeg).
  const bool normal_offered = s.model.normals && !(t.normal_jump_deg > kCreaseDeg);
  uint64_t evaluations = 0, evaluations_before_chosen = 0;
  int tried = 0, refined = 0;
  for (int lobes = 0; lobes <= s.model.lobes; ++lobes) {
    bool improved = false;
    for (const bool normals : {false, true}) {
      if (normals && !normal_offered) continue;
      const FitSettings c = candidate_settings(s, lobes, normals);
      const uint64_t before = evaluations;
      const ModelSpec full = full_model(lobes, normals);
      auto point = [&](const TexelFit& f) {
        std::vector<double> x(size_t(full.dim()));
        pack(full, f.params, x.data());
        return x;
      };
      auto losses_of = [&](const SampleFolds& fo, const ModelSpec& m, const Params& p) {
        std::vector<double> x(size_t(m.dim()));
        pack(m, p, x.data());
        return held_out_losses(fo, m, s.bounds, x, fold_lm, evaluations);
      };
      std::vector<std::vector<double>> starts;
      for (const Params& e : earlier) starts.push_back(embed(t, full, e));
      // Screened by LM first (from the simpler fits and the closed-form start); the method's
      // own search runs only where the screen says the candidate predicts better, or where the
      // choice so far is a poor fit (LM may miss a lobe that a few samples saw).
      TexelFit f = fit_model(t, with_lm(c), nullptr, starts);
      ++tried;
      evaluations += f.run.evaluations;
      // Whether fit g (of model m, losses l) replaces the choice. A candidate that explains its
      // samples replaces a poor fit whatever the folds say: a highlight seen by a few samples
      // cannot be validated by folds that hold them out, but a fit that misses it is known to
      // be wrong. A normal offset must also improve the held-out samples consistently (not
      // through a few of them: a tilt fitted to the resampling error where the footprint
      // straddles a crease) and predict whole held-out views better than a choice without one:
      // resampling error is structured per view, and folds of single samples let a tilt fitted
      // to it pass as a surface property.
      auto wins = [&](const TexelFit& g, const ModelSpec& m, const std::vector<double>& l) {
        if (!have || (chosen.status == TexelStatus::PoorFit && g.status != TexelStatus::PoorFit)) return true;
        if (!predicts_better(l, chosen_losses, s.selection_margin)) return false;
        if (!m.normals || chosen.normals || views().test.empty()) return true;
        if (!improves_consistently(l, chosen_losses, s.selection_normal_z)) return false;
        if (chosen_view_losses.empty())
          chosen_view_losses = losses_of(views(), full_model(chosen.lobes, chosen.normals), chosen.params);
        return predicts_better(losses_of(views(), m, g.params), chosen_view_losses, s.selection_margin);
      };
      const bool poor = have && chosen.status == TexelStatus::PoorFit;
      std::vector<double> losses = losses_of(folds, full, f.params);
      bool better = wins(f, full, losses);
      if ((better || (poor && lobes > 0)) && c.method != Method::LM) {
        starts.push_back(point(f));
        TexelFit g = fit_model(t, c, &bases.of(c.model), starts);
        ++refined;
        evaluations += g.run.evaluations;
        if (g.objective < f.objective) {
          f = std::move(g);
          losses = losses_of(folds, full, f.params);
          better = wins(f, full, losses);
        }
      }
      earlier.push_back(f.params);
      if (better) {
        chosen = std::move(f);
        chosen_losses = std::move(losses);
        chosen_view_losses.clear();
        evaluations_before_chosen = before;
        have = improved = true;
      }
    }
    // (A choice that still explains little of its samples, a poor fit, calls for the next
    // lobe count even so: one lobe can fit a texel worse than none where two are needed.)
    if (lobes >= 1 && !improved && chosen.status != TexelStatus::PoorFit) break;
  }
  // The chosen fit's history on the selection's evaluation count, ending at the total.
  for (auto& h : chosen.run.history) h.first += evaluations_before_chosen;
  chosen.run.history.push_back({evaluations, chosen.objective});
  chosen.run.evaluations = evaluations;
  chosen.run.message = "chose " + std::to_string(chosen.lobes) + (chosen.lobes == 1 ? " lobe" : " lobes") +
                       (chosen.normals ? " + normal" : "") + " of " + std::to_string(tried) + " candidates (" +
                       std::to_string(s.selection_folds) + "-fold CV; " + std::to_string(refined) + " searched by " +
                       to_string(s.method) + " after LM" +
                       (s.model.normals && !normal_offered
                            ? "; no normal offered: a crease of " + std::to_string(t.normal_jump_deg) + " deg near it"
                            : std::string()) +
                       "); " + chosen.run.message;
  chosen.run.seconds = seconds_since(t0);
  return chosen;
}

namespace {
// One tile: its own case bases, its texels in order (what makes results thread-independent).
std::vector<TexelFit> fit_tile(const std::vector<TexelData>& texels, size_t tile, const FitSettings& s) {
  const size_t T = size_t(s.tile_texels);
  CaseBases bases(size_t(s.case_capacity));
  std::vector<TexelFit> out;
  for (size_t i = tile * T; i < std::min(texels.size(), (tile + 1) * T); ++i) out.push_back(fit_texel(texels[i], s, bases));
  return out;
}
}  // namespace

std::vector<TexelFit> fit_texels(const std::vector<TexelData>& texels, const FitSettings& s,
                                 const std::function<void(size_t, size_t)>& progress) {
  s.validate("fit settings");
  std::vector<TexelFit> out(texels.size());
  const size_t T = size_t(s.tile_texels), tiles = (texels.size() + T - 1) / T;
  std::mutex mu;
  size_t done = 0;
  tbb::parallel_for(size_t(0), tiles, [&](size_t tile) {
    std::vector<TexelFit> fits = fit_tile(texels, tile, s);
    std::move(fits.begin(), fits.end(), out.begin() + tile * T);
    if (progress) {
      std::lock_guard<std::mutex> lock(mu);
      progress(++done, tiles);
    }
  });
  if (s.share_lobes) share_lobes(texels, out, s);
  return out;
}

std::string csv_header(const ModelSpec& m) {
  std::string h = "texel_id,status,samples,lobes,normal_fitted,rho_r,rho_g,rho_b";
  for (const std::string& c : family_model(m.family).columns(m)) h += "," + c;
  h += ",normal_theta_deg,normal_phi_deg,objective,rms,evaluations,iterations,seconds,termination,message";
  return h;
}

std::string csv_row(const TexelFit& f, const ModelSpec& m) {
  std::ostringstream o;
  char buf[64];
  auto num = [&](double v) {
    std::snprintf(buf, sizeof buf, "%.17g", v);
    o << ',' << buf;
  };
  o << f.id << ',' << to_string(f.status) << ',' << f.samples << ',' << f.lobes << ',' << (f.normals ? 1 : 0);
  for (int c = 0; c < 3; ++c) num(f.params.rho_d[c]);
  for (double v : family_model(m.family).values(m, f.params)) num(v);
  num(f.params.normal_theta() * 180 / std::numbers::pi);
  num(f.params.normal_phi() * 180 / std::numbers::pi);
  num(f.objective);
  num(f.rms);
  o << ',' << f.run.evaluations << ',' << f.run.iterations;
  std::snprintf(buf, sizeof buf, ",%.6f", f.run.seconds);
  o << buf << ',' << opt::to_string(f.run.termination) << ",\"" << f.run.message << "\"";
  return o.str();
}

std::string fit_config_hash(const nlohmann::json& settings, uint64_t samples_hash) {
  return hex16(hash_bytes(settings.dump(), samples_hash));
}

bool is_fit_file(const std::string& rel) {
  // fit.json, texels.csv, history.csv, tiles/tile_NNNNNN.csv and .history, tiles/shard_I_of_N.json
  static const std::regex kNames("fit\\.json|texels\\.csv|history\\.csv|tiles/tile_\\d+\\.(csv|history)|tiles/shard_\\d+_of_\\d+\\.json");
  return std::regex_match(rel, kNames);
}

namespace {
// A tile file ends with a line that makes it self-checking: "# cider tile I rows N hash H",
// H the hash of the bytes before that line. A resumed fit redoes a tile whose seal is
// missing or wrong (outside damage: a truncated or edited file).
std::string seal_tile(size_t tile, size_t rows, const std::string& body) {
  return body + "# cider tile " + std::to_string(tile) + " rows " + std::to_string(rows) + " hash " +
         hex16(hash_bytes(body)) + "\n";
}

// The tile's rows, or "" with `problem` set.
std::string unseal_tile(const fs::path& path, size_t tile, size_t rows, std::string& problem) {
  std::string bytes;
  try {
    bytes = read_file(path.string());
  } catch (const Error&) {
    problem = "missing or unreadable";
    return "";
  }
  const size_t last = bytes.size() >= 2 ? bytes.rfind('\n', bytes.size() - 2) : std::string::npos;
  const size_t start = last == std::string::npos ? 0 : last + 1;
  const std::string body = bytes.substr(0, start);
  const std::string expect = seal_tile(tile, rows, body).substr(start);
  if (bytes.compare(start, std::string::npos, expect) != 0) {
    problem = bytes.find("# cider tile", start) == start ? "its seal does not match its rows (damaged)"
                                                           : "it has no seal (truncated or damaged)";
    return "";
  }
  return body;
}
}  // namespace

namespace {

// A fit's wall time from its fit.json timings_s: this run, the earlier runs a resume
// continued, the fit whose tiles it copied, and the shards it merged (their wall times
// summed: the fit's cost, as if one process had fitted their tiles one after another).
double wall_of(const json& timings) {
  return timings.value("total", 0.0) + timings.value("earlier_runs", 0.0) + timings.value("tiles_from_s", 0.0) +
         timings.value("shards_s", 0.0);
}

// Checks what an existing fit.json in `out` allows (resume, or --force: its own files
// removed) and says what a resume continues: the earlier runs' seconds, and whether the fit
// is complete.
struct FitFolder {
  double earlier_runs_s = 0;  // the wall time of the runs a resume continues
  bool exists = false, complete = false;  // fit.json of this fit, and whether it says complete
};
FitFolder prepare_fit_folder(const fs::path& out, const std::string& hex, const SurfaceFitOptions& o) {
  const fs::path manifest = out / "fit.json";
  FitFolder f;
  if (fs::exists(manifest)) {
    json old = json::parse(std::ifstream(manifest), nullptr, false);
    const bool readable = !old.is_discarded();
    const int old_version = readable ? old.value("format_version", 0) : 0;
    bool same = readable && old_version == kFitFormatVersion && old.value("config_hash", "") == hex;
    if (same && o.resume && old.contains("timings_s"))  // (the shards' time is counted by the merge, from their records)
      f.earlier_runs_s = wall_of(old["timings_s"]) - old["timings_s"].value("shards_s", 0.0);
    if (!o.resume && !o.force)
      throw Error(manifest.string(), "already holds a fit; pass --resume to continue it or --force to replace it");
    if (!same && !o.force)
      throw Error(manifest.string(), !readable ? "is not readable JSON; use --force to replace the fit"
                                     : old_version != kFitFormatVersion
                                         ? "holds a fit in format_version " + std::to_string(old_version) +
                                               " (this cider writes " + std::to_string(kFitFormatVersion) +
                                               "); use --force to replace it"
                                         : "holds a fit of other samples or settings; use --force to replace it");
    if (!same || !o.resume) {
      remove_owned_files(out, is_fit_file, "a fit");  // --force: start over
    } else {
      f.exists = true;
      f.complete = old.value("status", "") == "complete";
    }
  }
  fs::create_directories(out / "tiles");
  return f;
}

// The tiles of a fit folder: tile t holds texels [t T, min((t + 1) T, texels)).
struct TileLayout {
  fs::path out;
  size_t texels, per_tile, count;
  TileLayout(fs::path dir, size_t n, size_t T) : out(std::move(dir)), texels(n), per_tile(T), count((n + T - 1) / T) {}
  fs::path rows_path(size_t tile) const {
    char name[32];
    std::snprintf(name, sizeof name, "tile_%06zu.csv", tile);
    return out / "tiles" / name;
  }
  fs::path history_path(size_t tile) const { return fs::path(rows_path(tile)).replace_extension(".history"); }
  size_t rows(size_t tile) const { return std::min(per_tile, texels - tile * per_tile); }
};

// The tiles to fit: missing, or damaged (named in sum.tiles_redone); counts the others done.
std::vector<size_t> tiles_to_fit(const TileLayout& L, SurfaceFitSummary& sum) {
  std::vector<size_t> todo;
  for (size_t t = 0; t < L.count; ++t) {
    if (!fs::exists(L.rows_path(t))) {  // the rows are written last: a tile without them was not finished
      todo.push_back(t);
      continue;
    }
    std::string problem;
    if (unseal_tile(L.rows_path(t), t, L.rows(t), problem).empty() && problem.empty()) problem = "empty";
    std::string history_problem;
    unseal_tile(L.history_path(t), t, L.rows(t), history_problem);
    if (problem.empty() && history_problem.empty()) {
      ++sum.tiles_done_before;
      continue;
    }
    const std::string why = !problem.empty() ? L.rows_path(t).filename().string() + ": " + problem
                                             : L.history_path(t).filename().string() + ": " + history_problem;
    std::fprintf(stderr, "fit: tile %zu is fitted again: %s\n", t, why.c_str());
    sum.tiles_redone.push_back({t, why});
    todo.push_back(t);
  }
  return todo;
}

// Fits the `todo` tiles in parallel, each written sealed as it finishes; counts into sum.
void fit_tiles(const std::vector<TexelData>& texels, const std::vector<size_t>& todo, const TileLayout& L,
               const FitSettings& s, bool progress, SurfaceFitSummary& sum) {
  if (progress && !todo.empty())
    std::fprintf(stderr, "fit: %zu of %zu tiles to fit (%zu texels each), %d threads\n", todo.size(), L.count,
                 L.per_tile,
                 int(std::min<size_t>(size_t(tbb::this_task_arena::max_concurrency()),
                                      tbb::global_control::active_value(tbb::global_control::max_allowed_parallelism))));
  Progress line("fit", "tile", todo.size(), progress, sum.tiles_done_before);
  std::mutex mu;
  size_t done = 0;
  std::atomic<uint64_t> evals{0};
  std::atomic<size_t> fitted{0}, too_few{0}, poor{0}, underdetermined{0}, unobserved{0};
  tbb::parallel_for(size_t(0), todo.size(), [&](size_t k) {
    const size_t tile = todo[k];
    std::string rows, history;
    const std::vector<TexelFit> fits = fit_tile(texels, tile, s);
    for (const TexelFit& f : fits) {
      rows += csv_row(f, s.model) + "\n";
      for (const auto& [ev, best] : f.run.history) {
        char line[96];
        std::snprintf(line, sizeof line, "%llu,%llu,%.17g\n", (unsigned long long)f.id, (unsigned long long)ev, best);
        history += line;
      }
      evals += f.run.evaluations;
      if (has_fit(f.status)) ++fitted;
      else ++too_few;
      if (f.status == TexelStatus::PoorFit) ++poor;
      if (f.status == TexelStatus::Underdetermined) ++underdetermined;
      if (f.status == TexelStatus::LobeUnobserved) ++unobserved;
    }
    write_file_atomic(L.history_path(tile).string(), seal_tile(tile, fits.size(), history));
    write_file_atomic(L.rows_path(tile).string(), seal_tile(tile, fits.size(), rows));
    std::lock_guard<std::mutex> lock(mu);
    line.update(double(++done));
  });
  line.finish();
  sum.fitted = fitted;
  sum.too_few = too_few;
  sum.poor_fit = poor;
  sum.underdetermined = underdetermined;
  sum.lobe_unobserved = unobserved;
  sum.evaluations = evals;
}

// Texels per status and per termination over the whole fit (resumed tiles included), from
// the merged rows: the status is the second field, the termination the one before the
// quoted message.
struct RowCounts {
  std::map<std::string, size_t> status, termination;
  std::map<std::string, size_t> models;  // fitted texels per model ("2 lobes + normal")
};
RowCounts count_rows(const std::string& csv) {
  RowCounts out;
  std::istringstream rows(csv);
  std::string line;
  std::getline(rows, line);  // the header
  while (std::getline(rows, line)) {
    const size_t a = line.find(','), b = a == std::string::npos ? a : line.find(',', a + 1);
    const size_t q = line.rfind(",\"");
    if (b == std::string::npos || q == std::string::npos || q <= b) continue;
    const size_t c = line.rfind(',', q - 1);
    const std::string status = line.substr(a + 1, b - a - 1);
    ++out.status[status];
    ++out.termination[line.substr(c + 1, q - c - 1)];
    // samples, lobes, normal_fitted follow the status
    const size_t d = line.find(',', b + 1), e = d == std::string::npos ? d : line.find(',', d + 1),
                 g = e == std::string::npos ? e : line.find(',', e + 1);
    if (g == std::string::npos || status == to_string(TexelStatus::TooFewSamples)) continue;
    const std::string lobes = line.substr(d + 1, e - d - 1);
    ++out.models[lobes + (lobes == "1" ? " lobe" : " lobes") + (line.substr(e + 1, g - e - 1) == "1" ? " + normal" : "")];
  }
  return out;
}

// The tiles of the complete fit in `from` into L's folder where L has none yet, after checking
// that `from` fitted the same samples with settings that differ from s at most in sharing.
// Returns the source fit's wall seconds if any tile was copied (they are this fit's too).
double copy_tiles(const std::string& from, const FitSettings& s, uint64_t samples_hash, const TileLayout& L) {
  const fs::path src(from), manifest = src / "fit.json";
  const SurfaceFit source = read_surface_fit(from);  // complete, of this format, its files verified
  const json settings = source.info.value("settings", json());
  if (source.info.value("config_hash", "") != fit_config_hash(settings, samples_hash))
    throw Error(manifest.string(), "fitted other samples: its tiles cannot be reused");
  if (!differ_only_in_sharing(FitSettings::from_json(settings, manifest.string()), s))
    throw Error(manifest.string(), "has settings that differ in more than sharing: its tiles cannot be reused");
  const TileLayout theirs_layout(src, L.texels, L.per_tile);
  bool copied = false;
  for (size_t t = 0; t < L.count; ++t) {
    if (fs::exists(L.rows_path(t))) continue;
    // History first, rows last: a tile without its rows counts as unfinished.
    write_file_atomic(L.history_path(t).string(), read_file(theirs_layout.history_path(t).string()));
    write_file_atomic(L.rows_path(t).string(), read_file(theirs_layout.rows_path(t).string()));
    copied = true;
  }
  return copied ? source.wall_seconds() : 0.0;
}

// Warnings over the whole fit: most of the surface unfitted, or many poor fits.
std::vector<std::string> fit_warnings(const std::vector<TexelData>& texels, const RowCounts& counts, const FitSettings& s) {
  std::vector<std::string> out;
  size_t most_samples = 0;
  for (const TexelData& t : texels) most_samples = std::max(most_samples, t.size());
  auto count = [&](TexelStatus st) {
    const auto it = counts.status.find(to_string(st));
    return it == counts.status.end() ? size_t(0) : it->second;
  };
  const size_t all_too_few = count(TexelStatus::TooFewSamples), all_poor = count(TexelStatus::PoorFit);
  const size_t all_fitted = texels.size() - all_too_few;
  if (all_fitted == 0)
    out.push_back("no texel has enough samples to be fitted (min_samples " + std::to_string(s.min_samples) +
                  "; the most any texel has: " + std::to_string(most_samples) + ")");
  else if (2 * all_too_few > texels.size())
    out.push_back(std::to_string(all_too_few) + " of " + std::to_string(texels.size()) +
                  " texels have fewer than min_samples (" + std::to_string(s.min_samples) + ") samples and are not fitted");
  if (all_fitted && 10 * all_poor > all_fitted)
    out.push_back(std::to_string(all_poor) + " of " + std::to_string(all_fitted) +
                  " fitted texels are poor fits (residual RMS above " + fmt(kPoorFitRatio) +
                  " x the samples' RMS): the model misses what they saw (a normal not estimated, too few lobes?)");
  return out;
}

}  // namespace

namespace {
fs::path shard_record_path(const fs::path& out, const Shard& sh) { return out / "tiles" / sh.record_name("shard"); }

// The shard records a merge finds (tiles/shard_I_of_N.json), in name order.
json shard_records(const TileLayout& L) {
  json out = json::array();
  for (const fs::path& p : shard_record_files(L.out / "tiles", "shard")) {
    json r = json::parse(std::ifstream(p), nullptr, false);
    if (r.is_discarded() || !r.is_object()) throw Error(p.string(), "is not a shard record (JSON object); delete it and fit that shard again");
    out.push_back(r);
  }
  return out;
}

// One shard's tiles (SurfaceFitOptions::shard): as a resume of the same fit, never touching
// another shard's files; fit.json is created only where there is none (its content is the
// same for every shard), and a complete fit is left as it is.
SurfaceFitSummary fit_shard(const std::vector<TexelData>& texels, const FitSettings& s, const SurfaceFitOptions& o,
                            const std::string& hex, const json& m, const TileLayout& tiles,
                            std::chrono::steady_clock::time_point t0) {
  const fs::path out(o.out_dir), manifest = out / "fit.json";
  if (o.force)
    throw Error("--shard", "cannot be combined with --force (it would delete the other shards' tiles); remove the fit "
                           "folder's files with a fit without --shard and --force, then start the shards");
  if (!o.tiles_from.empty()) throw Error("--shard", "cannot be combined with copying another fit's tiles");
  SurfaceFitSummary sum;
  sum.texels = texels.size();
  sum.merged = false;
  SurfaceFitOptions as_resume = o;  // a shard continues its fit's folder, refusing any other fit's
  as_resume.resume = true;
  const FitFolder folder = prepare_fit_folder(out, hex, as_resume);
  if (folder.complete) {
    std::fprintf(stderr, "fit: shard %s: the fit is already complete\n", o.shard.to_string().c_str());
    return sum;
  }
  // fit.json where there is none, created once however many shards start together (a
  // sibling's, of other settings, is refused as any other fit's).
  if (!folder.exists) {
    const fs::path temp = partial_path(shard_record_path(out, o.shard).replace_extension(".fit.json"));
    if (!create_file_atomic(manifest.string(), m.dump(2) + "\n", temp.string())) prepare_fit_folder(out, hex, as_resume);
  }
  std::vector<size_t> mine;
  for (size_t t : tiles_to_fit(tiles, sum))
    if (o.shard.covers(t)) mine.push_back(t);
  fit_tiles(texels, mine, tiles, s, o.progress, sum);
  sum.seconds = seconds_since(t0);
  const json record = {{"shard", o.shard.to_string()}, {"tiles_fitted", mine.size()}, {"texels_fitted", sum.fitted},
                       {"evaluations", sum.evaluations}, {"seconds", sum.seconds}, {"peak_rss_mb", peak_memory_mb()}};
  write_file_atomic(shard_record_path(out, o.shard).string(), record.dump(2) + "\n");
  std::fprintf(stderr, "fit: shard %s: %zu tiles fitted in %.1f s; fit again without --shard (with --resume) to merge "
                       "once every shard has finished\n",
               o.shard.to_string().c_str(), mine.size(), sum.seconds);
  return sum;
}
}  // namespace

SurfaceFitSummary fit_samples_file(const std::string& samples_path, const FitSettings& s, const SurfaceFitOptions& o) {
  auto t0 = std::chrono::steady_clock::now();
  s.validate("fit settings");
  if (s.refine.enabled)
    throw Error("fit settings", "refine needs the capture the samples were read from: cider refine or cider run's +refine "
                                "refines a finished fit");
  SamplesFile file = read_samples(samples_path);
  std::vector<TexelData> texels(file.texels.size());
  if (s.sample_weights.mode == SampleWeighting::Sigma && !file.has_sigma())
    throw Error(samples_path, "is a samples file of version " + std::to_string(file.version) +
                                  ", without a sigma per sample, but the fit weighs samples by sigma: resample the "
                                  "capture again (cider resample), or fit with --sample-weights none");
  for (size_t i = 0; i < texels.size(); ++i) texels[i] = file.texel(i);

  const std::string hex = fit_config_hash(s.to_json(), file.content_hash);
  const fs::path out(o.out_dir), manifest = out / "fit.json";
  const FolderLock lock(out, !o.shard.whole(), "cider fit");
  json m = {{"format", "cider-fit"}, {"format_version", kFitFormatVersion}, {"software", software_json()}, {"samples", samples_path}, {"config_hash", hex},
            {"settings", s.to_json()}, {"status", "running"}, {"texels", texels.size()}};
  auto write_manifest = [&] { write_file_atomic(manifest.string(), m.dump(2) + "\n"); };
  const TileLayout tiles(out, texels.size(), size_t(s.tile_texels));
  if (!o.shard.whole()) return fit_shard(texels, s, o, hex, m, tiles, t0);
  const double earlier_runs_s = prepare_fit_folder(out, hex, o).earlier_runs_s;
  write_manifest();
  // A fit stopped by an error (a full disk, a damaged tile) says so in fit.json: status
  // "failed" and why, where the disk lets that small write through (else it stays "running").
  try {
    const double tiles_from_s = o.tiles_from.empty() ? 0.0 : copy_tiles(o.tiles_from, s, file.content_hash, tiles);
    SurfaceFitSummary sum;
    sum.texels = texels.size();
    fit_tiles(texels, tiles_to_fit(tiles, sum), tiles, s, o.progress, sum);
    const json shards = shard_records(tiles);
    // Merge in texel order.
    std::string csv = csv_header(s.model) + "\n", history = "texel_id,evaluations,best_objective\n";
    for (size_t t = 0; t < tiles.count; ++t) {
      std::string problem;
      csv += unseal_tile(tiles.rows_path(t), t, tiles.rows(t), problem);
      history += unseal_tile(tiles.history_path(t), t, tiles.rows(t), problem);
      if (!problem.empty())  // damaged while this run was merging: nothing to trust, say so
        throw Error(tiles.rows_path(t).string(), problem + "; run the fit again with --resume");
    }
    if (s.share_lobes) {  // after every tile: the pass needs all texels' fits (deterministic, so not resumed)
      std::istringstream in(csv);
      std::vector<std::string> rows;
      std::vector<TexelFit> fits;
      for (std::string line; std::getline(in, line);) rows.push_back(line);
      for (size_t i = 1; i < rows.size(); ++i) fits.push_back(parse_csv_row(rows[i], s.model, (out / "tiles").string()));
      const ShareSummary share = share_lobes(texels, fits, s);
      for (size_t i : share.changed) rows[i + 1] = csv_row(fits[i], s.model);
      csv.clear();
      for (const std::string& r : rows) csv += r + "\n";
      sum.evaluations += share.evaluations;
      m["sharing"] = {{"donors", share.donors}, {"receivers", share.receivers}, {"shared", share.changed.size()},
                      {"evaluations", share.evaluations}};
      std::fprintf(stderr, "fit: shared lobes: %zu of %zu texels with an unseen lobe took one from %zu texels that saw theirs\n",
                   share.changed.size(), share.receivers, share.donors);
    }
    FileLedger files;
    files.add("texels.csv", write_file_atomic((out / "texels.csv").string(), csv));
    files.add("history.csv", write_file_atomic((out / "history.csv").string(), history));
    m["files"] = files.to_json();
    sum.seconds = seconds_since(t0);
    const RowCounts counts = count_rows(csv);
    sum.warnings = fit_warnings(texels, counts, s);
    for (const std::string& w : sum.warnings) std::fprintf(stderr, "fit: warning: %s\n", w.c_str());
    m["warnings"] = sum.warnings;
    m["terminations"] = counts.termination;
    m["models"] = counts.models;
    m["status"] = "complete";
    m["timings_s"] = {{"total", sum.seconds}, {"earlier_runs", earlier_runs_s}, {"tiles_done_before", sum.tiles_done_before}};
    if (!shards.empty()) {  // the shards' own wall times: the fit's cost, not its elapsed time
      m["timings_s"]["shards"] = shards;
      double shards_s = 0;
      for (const json& r : shards) shards_s += r.value("seconds", 0.0);
      m["timings_s"]["shards_s"] = shards_s;
    }
    if (tiles_from_s > 0) {
      m["timings_s"]["tiles_from"] = o.tiles_from;  // the per-texel fits, and their wall time
      m["timings_s"]["tiles_from_s"] = tiles_from_s;
    }
    json redone = json::array();
    for (const auto& [t, why] : sum.tiles_redone) redone.push_back({{"tile", t}, {"why", why}});
    m["tiles_fitted_again"] = redone;
    m["this_run"] = {{"texels_fitted", sum.fitted}, {"too_few_samples", sum.too_few}, {"poor_fit", sum.poor_fit},
                     {"underdetermined", sum.underdetermined}, {"lobe_unobserved", sum.lobe_unobserved},
                     {"evaluations", sum.evaluations}};
    write_manifest();
    return sum;
  } catch (const std::exception& e) {
    m["status"] = "failed";
    m["error"] = e.what();
    try {
      write_manifest();
    } catch (const std::exception&) {
    }
    throw;
  }
}

double SurfaceFit::wall_seconds() const { return info.contains("timings_s") ? wall_of(info["timings_s"]) : 0.0; }

TexelFit parse_csv_row(const std::string& line, const ModelSpec& model, const std::string& where) {
  const std::string header = csv_header(model);
  const size_t expect_fields = size_t(std::count(header.begin(), header.end(), ',')) + 1;
  const FamilyModel& family = family_model(model.family);
  std::vector<double> specular(family.columns(model).size());  // the row's specular parameters
  // The message is the last field, quoted; before it the termination, before that plain numbers.
  const size_t q = line.find('"'), q_end = line.rfind('"');
  if (q == std::string::npos || q_end == q || q_end + 1 != line.size())
    throw Error(where, "the row must end with the quoted message");
  const std::string message = line.substr(q + 1, q_end - q - 1);
  std::vector<std::string> f;
  for (size_t start = 0; start < q;) {
    size_t comma = line.find(',', start);
    if (comma == std::string::npos || comma >= q) throw Error(where, "malformed row");
    f.push_back(line.substr(start, comma - start));
    start = comma + 1;
  }
  if (f.size() + 1 != expect_fields)
    throw Error(where, "expected " + std::to_string(expect_fields) + " fields, found " + std::to_string(f.size() + 1));
  auto number = [&](size_t i) {
    char* end = nullptr;
    double v = std::strtod(f[i].c_str(), &end);
    if (f[i].empty() || *end != '\0' || !std::isfinite(v)) throw Error(where, "field " + std::to_string(i + 1) + " is not a finite number: \"" + f[i] + "\"");
    return v;
  };
  TexelFit t;
  t.id = uint64_t(number(0));
  t.status = parse_texel_status(f[1], where);
  t.samples = size_t(number(2));
  t.lobes = int(number(3));
  t.normals = number(4) != 0;
  if (t.lobes < 0 || t.lobes > model.lobes || (t.normals && !model.normals) || (f[4] != "0" && f[4] != "1"))
    throw Error(where, "lobes " + f[3] + " and normal_fitted " + f[4] + " are not a sub-model of fit.json's model (" +
                           model.describe() + ")");
  size_t i = 5;
  for (int c = 0; c < 3; ++c) t.params.rho_d[c] = number(i++);
  for (double& x : specular) x = number(i++);
  family.set_values(model, specular.data(), t.params);
  if (t.params.family == Family::Lafortune) t.params.lobe_count = t.lobes;
  double theta = number(i++) * std::numbers::pi / 180, phi = number(i++) * std::numbers::pi / 180;
  t.params.normal_a = std::tan(theta) * std::cos(phi);
  t.params.normal_b = std::tan(theta) * std::sin(phi);
  t.objective = number(i++);
  t.rms = number(i++);
  t.run.evaluations = uint64_t(number(i++));
  t.run.iterations = int(number(i++));
  t.run.seconds = number(i++);
  t.run.termination = opt::parse_termination(f.back(), where);
  t.run.message = message;
  return t;
}

SurfaceFit read_surface_fit(const std::string& dir) {
  SurfaceFit out;
  const fs::path manifest = fs::path(dir) / "fit.json", csv_path = fs::path(dir) / "texels.csv";
  std::ifstream mf(manifest);
  if (!mf) throw Error(manifest.string(), "no fit here (cannot open fit.json)");
  out.info = json::parse(mf, nullptr, false);
  if (out.info.is_discarded()) throw Error(manifest.string(), "not a cider fit manifest (not JSON)");
  check_format(out.info, manifest.string(), "cider-fit", kFitFormatVersion, kFitFormatVersion);
  // "running" with the folder's lock free: the process was killed, or stopped by an error it
  // could not record (a full disk).
  if (out.info.value("status", "") == "running" && !FolderLock::held(dir))
    throw Error(manifest.string(), "the fit stopped before it finished (fit.json says \"running\" but no process holds "
                                   "the folder: it was killed, or stopped by an error it could not record, such as a "
                                   "full disk): finish it with cider fit --resume");
  if (out.info.value("status", "") != "complete")
    throw Error(manifest.string(), "the fit is unfinished (status \"" + out.info.value("status", "?") + "\"" +
                                       (out.info.contains("error") ? ": " + out.info.value("error", "") : std::string()) +
                                       "): finish it with cider fit --resume");
  try {
    const json& m = out.info.at("settings").at("model");
    out.model.family = parse_family(m.at("family").get<std::string>(), manifest.string() + ": settings.model.family");
    out.model.lobes = m.at("lobes").get<int>();
    out.model.normals = m.at("normals").get<bool>();
    out.model.project_diffuse = m.at("project_diffuse").get<bool>();
    out.model.peak_bound = m.value("peak_bound", false);
  } catch (const json::exception& e) {
    throw Error(manifest.string(), std::string("settings.model: ") + e.what());
  }
  if (out.model.lobes < 1 || out.model.lobes > Lafortune::kMaxModelLobes) throw Error(manifest.string(), "settings.model.lobes out of range");
  if (out.info.contains("files")) {  // fits written before files were recorded have none
    const std::string problem = FileLedger::from_json(out.info["files"], manifest.string()).problem(dir, {"texels.csv"});
    if (!problem.empty()) throw Error(csv_path.string(), problem.substr(problem.find(": ") + 2) + "; run the fit again with --resume");
  }
  std::ifstream in(csv_path);
  if (!in) throw Error(csv_path.string(), "cannot open");
  std::string line;
  std::getline(in, line);
  if (line != csv_header(out.model)) throw Error(csv_path.string(), "header does not match fit.json's model");
  size_t line_no = 1;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.empty()) continue;
    const std::string where = csv_path.string() + ":" + std::to_string(line_no);
    TexelFit t = parse_csv_row(line, out.model, where);
    if (t.id != out.texels.size()) throw Error(where, "texel ids are not consecutive (expected " + std::to_string(out.texels.size()) + ")");
    out.texels.push_back(std::move(t));
  }
  if (out.texels.size() != out.info.value("texels", size_t(0)))
    throw Error(csv_path.string(), "holds " + std::to_string(out.texels.size()) + " texels, fit.json says " +
                                       std::to_string(out.info.value("texels", size_t(0))));
  return out;
}

}  // namespace cider::fit
