#pragma once
// Reports a person can read: report.json (every method's summary numbers and where its full
// numbers are), report.md (the summary table, stage timings, the plots) and PNG plots drawn
// by eval/plots.py with Debian's python3-matplotlib (skipped, with a note, without it).
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace cider::eval {

struct ReportEntry {
  std::string name;      // e.g. "cider", "lm", "cider+normals"
  std::string eval_dir;  // relative to the report folder (or absolute)
  std::string fit_dir;
};

// Reads each entry's eval.json and writes OUT/report.json, OUT/report.md and OUT/plots/.
// `stages` (optional) holds the pipeline's per-stage timings for the report; `warnings` the
// stages' warnings (render preflight, resampling), listed first in report.md.
nlohmann::json write_report(const std::string& out_dir, const std::vector<ReportEntry>& entries,
                            const nlohmann::json& stages = nlohmann::json::array(), bool plots = true,
                            const nlohmann::json& warnings = nlohmann::json::array());

// The Markdown summary table of a report.json.
std::string summary_table(const nlohmann::json& report);

// Runs eval/plots.py on a report.json; returns the plot files it made (empty, with a message
// on stderr, when python3 with matplotlib is missing). write_report then also writes
// report.html (eval/report_html.py).
std::vector<std::string> make_plots(const std::string& report_json);

}  // namespace cider::eval
