#include "cider/eval/report.h"

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

#include "cider/data_files.h"
#include "cider/error.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/fit/surface.h"
#include "cider/fit/model.h"

namespace cider::eval {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string cell(const json& v, const char* format, double scale = 1.0) {
  if (!v.is_number()) return "–";
  char b[64];
  std::snprintf(b, sizeof b, format, v.get<double>() * scale);
  return b;
}


// "0.12 (300) / 0.5 (200) / 0.93 (250)": median relative BRDF error over all directions and
// texel count per coverage class.
std::string by_coverage(const json& m) {
  if (!m.contains("brdf_relative_rmse_by_coverage")) return "–";
  std::string out;
  for (const char* c : {"observed", "weakly_observed", "unobserved"}) {
    const json& v = m["brdf_relative_rmse_by_coverage"].value(c, json::object());
    if (!out.empty()) out += " / ";
    out += cell(v.value("median", json(nullptr)), "%.3g") + " (" + std::to_string(v.value("texels", 0)) + ")";
  }
  return out;
}

std::string python() {
  // Debian's interpreter carries python3-matplotlib; a pyenv or venv python3 on PATH may not.
  return fs::exists("/usr/bin/python3") ? "/usr/bin/python3" : "python3";
}

}  // namespace

std::string summary_table(const json& report) {
  std::ostringstream o;
  o << "| method | PSNR train (dB) | PSNR held-out (dB) | BRDF rel. error, observed dirs (median) | BRDF rel. error, "
       "all dirs (median) | all dirs by lobe coverage: observed / weakly / unobserved texels | rho_d abs. error (median) | "
       "normal error (deg, median) | fit wall (s) | evals/texel | ms/texel (median) |\n"
       "|---|---|---|---|---|---|---|---|---|---|---|\n";
  double ceil_train = NAN, ceil_held = NAN;
  // The reachable ceilings, one per model class (with and without normals).
  double reach[2][2] = {{NAN, NAN}, {NAN, NAN}};
  for (const json& m : report.at("methods")) {
    o << "| " << m.value("name", "?") << " | " << cell(m["psnr_train_db"], "%.2f") << " | "
      << cell(m["psnr_heldout_db"], "%.2f") << " | " << cell(m["brdf_relative_rmse_observed"], "%.3g") << " | "
      << cell(m["brdf_relative_rmse"], "%.3g") << " | " << by_coverage(m) << " | " << cell(m["rho_d_abs_error"], "%.3g") << " | "
      << cell(m["normal_error_deg"], "%.2f") << " | " << cell(m["fit_wall_s"], "%.1f") << " | "
      << cell(m["evals_per_texel"], "%.0f") << " | " << cell(m["seconds_per_texel"], "%.2f", 1e3) << " |\n";
    if (m["psnr_train_truth_at_texels_db"].is_number()) ceil_train = m["psnr_train_truth_at_texels_db"].get<double>();
    if (m["psnr_heldout_truth_at_texels_db"].is_number()) ceil_held = m["psnr_heldout_truth_at_texels_db"].get<double>();
    const int cls = m.contains("model") && m["model"].value("normals", false) ? 1 : 0;
    if (m.value("psnr_train_reachable_db", json()).is_number()) reach[cls][0] = m["psnr_train_reachable_db"].get<double>();
    if (m.value("psnr_heldout_reachable_db", json()).is_number()) reach[cls][1] = m["psnr_heldout_reachable_db"].get<double>();
  }
  if (std::isfinite(ceil_train))
    o << "| *truth at points (no per-texel fit reaches it)* | " << cell(json(ceil_train), "%.2f") << " | "
      << cell(json(ceil_held), "%.2f") << " | 0 | 0 | 0 | 0 | 0 | | | |\n";
  // A ceiling for per-texel fits (the texel centres' truth through the maps); maps refined
  // against the pixels (+refine) can exceed it (docs/fitting.md, "Resolution").
  const char* reach_name[2] = {"*truth at texels, mesh normals (reachable by per-texel fits without normals)*",
                               "*truth at texels, true normals (reachable by per-texel fits with normals)*"};
  for (int c = 0; c < 2; ++c)
    if (std::isfinite(reach[c][0]))
      o << "| " << reach_name[c] << " | " << cell(json(reach[c][0]), "%.2f") << " | " << cell(json(reach[c][1]), "%.2f")
        << " | | 0 | | 0 | " << (c ? "0" : "") << " | | | |\n";
  return o.str();
}

static std::string budget_tables(const json& report) {
  std::ostringstream o;
  bool any = false;
  for (const json& m : report.at("methods")) {
    if (m.contains("budget_availability"))
      o << "Error budget of " << m.value("name", "?") << ": " << m["budget_availability"].get<std::string>() << ".\n\n";
    if (!m.contains("budget")) continue;
    if (!any) {
      o << "## Error budget\n\nEach rung substitutes ground truth for one stage; the drop from one rung to the next is "
           "that stage's cost (definitions: docs/evaluation.md). Every rung of a method is scored over the same pixels.\n\n";
      any = true;
    }
    o << "### " << m.value("name", "?") << "\n\n| rung | PSNR train (dB) | PSNR held-out (dB) | drop train / held-out (dB) | "
         "BRDF rel. error, observed dirs | BRDF rel. error, all dirs | normal error (deg) | sample rel. RMSE |\n"
         "|---|---|---|---|---|---|---|---|\n";
    const json& b = m["budget"];
    const json& costs = m.value("budget_costs_db", json::array());
    size_t k = 0;
    for (const char* rung : {"truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras", "as_measured"}) {
      if (!b.contains(rung)) continue;
      const json& r = b[rung];
      std::string drop = "";
      if (k > 0 && k - 1 < costs.size())
        drop = cell(costs[k - 1]["train_db"], "%+.2f") + " / " + cell(costs[k - 1]["heldout_db"], "%+.2f") + " (" +
               costs[k - 1].value("stage", "") + ")";
      o << "| " << rung << " | " << cell(r["psnr_train_db"], "%.2f") << " | " << cell(r["psnr_heldout_db"], "%.2f")
        << " | " << drop << " | " << cell(r["brdf_relative_rmse_observed"], "%.3g") << " | "
        << cell(r["brdf_relative_rmse"], "%.3g") << " | " << cell(r["normal_error_deg"], "%.2f") << " | "
        << cell(r["sample_relative_rmse"], "%.3g") << " |\n";
      ++k;
    }
    if (m.contains("budget_order_note")) o << "\nNot ordered: " << m["budget_order_note"].get<std::string>() << ".\n";
    o << "\n";
  }
  return o.str();
}

static std::string sample_error_text(const json& s) {
  if (!s.is_object() || !s.value("scored", false)) return "";
  std::ostringstream o;
  const json& r = s["relative_error"];
  const json& h = s["highlight"];
  o << "## Samples against the truth\n\n" << s.value("samples", 0) << " samples; relative error median "
    << cell(r["median"], "%.3g") << ", p90 " << cell(r["p90"], "%.3g") << ", p99 " << cell(r["p99"], "%.3g")
    << "; relative RMSE " << cell(s["relative_rmse"], "%.3g") << ". Highlight samples (" << h.value("definition", "")
    << "): " << h.value("samples", 0) << " (" << cell(h["share_of_samples"], "%.1f%%", 100) << " of all), carrying "
    << cell(h["share_of_squared_error"], "%.1f%%", 100) << " of the squared error; their relative error median "
    << cell(h["relative_error"]["median"], "%.3g") << ".\n\n";
  if (s.contains("sigma_calibration")) {
    o << "How well each sample's sigma (docs/fitting.md, \"Sample weights\") predicts its error: RMS error / RMS sigma by "
         "sigma quantile (1 = calibrated):";
    const char* sep = " ";
    for (const json& b : s["sigma_calibration"]["bins"]) {
      o << sep << cell(b["quantiles"][0], "%.0f", 100) << "-" << cell(b["quantiles"][1], "%.0f%%", 100) << ": "
        << cell(b["ratio"], "%.2f") << " (RMS sigma " << cell(b["rms_sigma"], "%.2g") << ")";
      sep = "; ";
    }
    o << ".\n\n";
  }
  return o.str();
}

namespace {

// Runs the bundled script eval/NAME on a report.json with python3-matplotlib (make_plots checks
// it is there); its stdout lines (the files it made), or nothing, with a message, when the
// script is missing.
std::vector<std::string> run_report_script(const std::string& name, const std::string& report_json) {
  std::string script;
  try {
    script = bundled_file("eval/" + name);
  } catch (const Error& e) {
    std::fprintf(stderr, "[report] %s: skipped\n", e.what());
    return {};
  }
  const std::string cmd = python() + " '" + script + "' '" + report_json + "'";
  std::unique_ptr<FILE, int (*)(FILE*)> pipe(popen(cmd.c_str(), "r"), pclose);
  if (!pipe) throw Error(script, "cannot run");
  std::vector<std::string> files;
  std::array<char, 512> buf;
  std::string line;
  while (fgets(buf.data(), int(buf.size()), pipe.get())) {
    line = buf.data();
    while (!line.empty() && (line.back() == '\n' || line.back() == '\r')) line.pop_back();
    if (!line.empty()) files.push_back(line);
  }
  int rc = pclose(pipe.release());
  if (rc != 0) throw Error(script, "failed on " + report_json + " (exit status " + std::to_string(rc) + ")");
  return files;
}

}  // namespace

std::vector<std::string> make_plots(const std::string& report_json) {
  if (std::system((python() + " -c 'import matplotlib, numpy' >/dev/null 2>&1").c_str()) != 0) {
    std::fprintf(stderr, "[report] python3-matplotlib is not installed: no plots (scripts/deps.sh installs it)\n");
    return {};
  }
  return run_report_script("plots.py", report_json);
}

json write_report(const std::string& out_dir, const std::vector<ReportEntry>& entries, const json& stages, bool plots,
                  const json& warnings) {
  fs::create_directories(out_dir);
  json methods = json::array();
  json convention, samples_vs_truth;
  for (const ReportEntry& e : entries) {
    const fs::path eval_dir = fs::path(e.eval_dir).is_absolute() ? fs::path(e.eval_dir) : fs::path(out_dir) / e.eval_dir;
    const fs::path path = eval_dir / "eval.json";
    std::ifstream f(path);
    if (!f) throw Error(path.string(), "missing: run cider eval first");
    json ev = json::parse(f, nullptr, false);
    if (ev.is_discarded()) throw Error(path.string(), "not an eval.json (not JSON)");
    check_format(ev, path.string(), "cider-eval", 1, 1);
    if (convention.is_null()) convention = ev["convention"];
    json m = ev.at("summary");
    m.erase("summary_note");
    m["name"] = e.name;
    m["method"] = ev["method"];
    m["preset"] = ev["preset"];
    m["model"] = ev["model"];
    m["eval"] = e.eval_dir;
    m["fit"] = e.fit_dir;
    m["texels_fitted"] = ev["truth"]["texels_scored"];
    m["texel_statuses"] = ev["speed"].value("texel_statuses", json(nullptr));
    m["rho_d_abs_error"] = ev["truth"]["rho_d_abs_error"]["median"];
    m["normal_error_applies"] = ev["truth"]["normal_error_applies"];
    m["scored_pixel_fraction"] = ev["pixels"]["scored_fraction"];
    if (ev.contains("budget") && ev["budget"].contains("rungs")) {
      const json& b = ev["budget"];
      m["budget"] = json::object();
      for (const auto& [rung, v] : b["rungs"].items()) {
        json r = json::object();
        for (const char* k : {"psnr_train_db", "psnr_heldout_db", "brdf_relative_rmse", "brdf_relative_rmse_observed",
                              "brdf_rmse", "rho_d_abs_error", "normal_error_deg", "sample_relative_rmse"})
          r[k] = v.value(k, json(nullptr));
        m["budget"][rung] = r;
      }
      m["budget_costs_db"] = b["costs_db"];
      m["budget_ordered"] = b["ordered"];
      if (b.contains("order_note")) m["budget_order_note"] = b["order_note"];
    }
    if (ev.contains("budget") && !ev["budget"].contains("rungs"))
      m["budget_availability"] = ev["budget"].value("availability", "not available");
    if (samples_vs_truth.is_null() && ev.contains("samples_vs_truth")) samples_vs_truth = ev["samples_vs_truth"];
    methods.push_back(m);
  }
  const std::string pairs = std::to_string(fit::brdf_error_directions().size());
  json report = {{"format", "cider-report"},
                 {"format_version", 1},
                 {"software", software_json()},
                 {"convention", convention},
                 {"methods", methods},
                 {"stages", stages},
                 {"warnings", warnings},
                 {"samples_vs_truth", samples_vs_truth},
                 {"notes",
                  {{"brdf", "relative RMS of f_r(fit) - f_r(truth) over RGB: 'observed' at each texel's sample directions, "
                            "'all' over a fixed set of " + pairs + " direction pairs (scores extrapolation too); medians over texels"},
                   {"ceiling", "psnr_*_truth_at_texels_db: re-render with the true BRDF of each point's texel in the "
                               "point's own true frame (the budget's truth_at_points); psnr_*_reachable_db: the true BRDF "
                               "and normal per texel through the fitted-map path (truth_at_texels), what a fit can reach"},
                   {"time", "fit_wall_s: the fit stage's wall time on all threads; seconds_per_texel: median per-texel "
                            "time in one thread"}}}};
  const fs::path rj = fs::path(out_dir) / "report.json";
  write_file_atomic(rj.string(), report.dump(2) + "\n");
  std::vector<std::string> files;
  if (plots) files = make_plots(fs::absolute(rj).string());
  report["plots"] = files;
  write_file_atomic(rj.string(), report.dump(2) + "\n");

  std::ostringstream md;
  md << "# cider report\n\n";
  if (warnings.is_array() && !warnings.empty()) {
    md << "## Warnings\n\n";
    for (const json& w : warnings) md << "- " << w.get<std::string>() << "\n";
    md << "\n";
  }
  md << summary_table(report) << "\n";
  md << "\"–\": not measured (nothing to score, e.g. no held-out pixel on a fitted texel, or no truth for the scene).\n\n";
  md << "PSNR convention: " << convention.value("tone", "") << ", peak "
     << cell(convention["peak_radiance_W_m2_sr"], "%.4g") << " W m^-2 sr^-1 (white level "
     << cell(convention["white_level"], "%.2f") << "); " << convention.value("psnr", "") << ".\n\n";
  md << "BRDF errors are relative RMS differences of f_r against the truth: at each texel's own sample directions "
        "(observed) and over a fixed set of " << pairs << " direction pairs (all: includes extrapolation to directions no camera "
        "saw). Medians over fitted texels; full distributions in each method's eval.json.\n\n";
  md << budget_tables(report);
  md << "## Texel statuses\n\nok: fitted; lobe_unobserved: a lobe that matters peaks where no sample reached "
     << cider::fmt(fit::kUnseenLobe) << " of its peak (its shape is extrapolated); poor_fit: residual RMS above "
     << cider::fmt(fit::kPoorFitRatio)
     << " x the samples' own RMS; underdetermined: fewer residuals (3 x samples) than parameters; too_few_samples: "
        "not fitted (docs/fitting.md).\n\n| method | ok | lobe_unobserved | poor_fit | underdetermined | too_few_samples |\n"
        "|---|---|---|---|---|---|\n";
  for (const json& m : methods) {
    const json& c = m.value("texel_statuses", json(nullptr));
    auto n = [&](const char* k) { return c.is_object() && c.contains(k) ? std::to_string(c[k].get<long>()) : std::string("n/a"); };
    md << "| " << m.value("name", "") << " | " << n("ok") << " | " << n("lobe_unobserved") << " | " << n("poor_fit") << " | "
       << n("underdetermined") << " | " << n("too_few_samples") << " |\n";
  }
  md << "\n";
  md << sample_error_text(samples_vs_truth);
  if (stages.is_array() && !stages.empty()) {
    md << "## Stages\n\n| stage | ran | seconds | note |\n|---|---|---|---|\n";
    for (const json& s : stages)
      md << "| " << s.value("stage", "") << " | " << (s.value("ran", false) ? "yes" : "up to date") << " | "
         << cell(s["seconds"], "%.2f") << " | " << s.value("note", "") << " |\n";
    md << "\n";
  }
  if (!files.empty()) {
    md << "## Plots\n\n";
    for (const std::string& f : files) md << "![" << fs::path(f).stem().string() << "](" << f << ")\n\n";
    md << "report.html holds this report with the compared views, to flip, slide and zoom (docs/evaluation.md).\n";
  }
  write_file_atomic((fs::path(out_dir) / "report.md").string(), md.str());
  // The self-contained HTML version (eval/report_html.py), where the plots could be drawn.
  if (!files.empty()) run_report_script("report_html.py", fs::absolute(rj).string());
  return report;
}

}  // namespace cider::eval
