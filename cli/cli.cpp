// The cider tool's command line (cider/cli.h): parse, dispatch to a subcommand (commands.h),
// which calls its stage library; all the work lives in the libraries.
#include "cider/cli.h"

#include <tbb/global_control.h>
#include <tbb/info.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <memory>

#include "cider/data_files.h"
#include "cider/error.h"
#include "cider/isa.h"
#include "commands.h"

namespace cider::cli {

CLI::Validator whole_number(uint64_t lo, uint64_t hi, const std::string& hint) {
  const std::string range = hi == UINT64_MAX ? ">= " + std::to_string(lo)
                                             : "in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]";
  return CLI::Validator(
      [=](std::string& v) -> std::string {
        size_t used = 0;
        uint64_t n = 0;
        try {
          if (!v.empty() && v[0] != '-') n = std::stoull(v, &used);
        } catch (const std::exception&) {
          used = 0;
        }
        if (v.empty() || used != v.size() || n < lo || n > hi) return "must be a whole number " + range + ", got " + v + hint;
        return "";
      },
      "INT " + range);
}

const CLI::Validator& seed_check() {
  static const CLI::Validator check = whole_number(0, UINT64_MAX, "");
  return check;
}
int Globals::used_threads() const { return threads > 0 ? threads : tbb::info::default_concurrency(); }

int run(const std::vector<std::string>& args, const RunContext& context) {
  CLI::App app{"cider: synthetic reflectance-measurement rig, recovery and scoring"};
  app.require_subcommand(1);
  // Options of cider itself (--threads) are also taken after the command's name: subcommands
  // inherit this and pass what they do not know to their parent.
  app.fallthrough();
  app.set_version_flag("--version", std::string("cider ") + CIDER_VERSION);
  app.add_flag_callback(
      "--data-dir",
      [] {
        std::printf("%s\n", cider::data_dir().c_str());  // cider::Error when there is none
        throw CLI::Success();
      },
      "print the folder of the bundled scenes, rigs and sweeps ($CIDER_DATA_DIR overrides it) and exit");
  Globals globals;
  globals.args = args;
  globals.executable = context.executable.empty() ? std::filesystem::read_symlink("/proc/self/exe").string()
                                                  : context.executable;
  app.add_option("--threads", globals.threads, "worker threads (default: all cores); results do not depend on it")
      ->check(whole_number(1, 4096, " (omit it for all cores)"));

  std::vector<Command> commands{add_render(app), add_calibrate(app), add_resample(app), add_fit(app),
                                add_methods(app), add_refine(app), add_eval(app),     add_run(app, globals), add_sweep(app, globals)};
  CLI::App* samples = app.add_subcommand("samples", "samples-file tools");
  samples->require_subcommand(1);
  commands.push_back(add_samples_synth(*samples));
  CLI::App* bench = app.add_subcommand("bench", "benchmarks (print a table)");
  bench->require_subcommand(1);
  commands.push_back(add_bench_fit(*bench));
  commands.push_back(add_bench_render(*bench, globals));

  std::vector<std::string> reversed(args.rbegin(), args.rend());  // CLI11 takes them last first
  std::unique_ptr<tbb::global_control> limit;
  try {  // parsing too: an option's callback (--data-dir) may throw cider::Error
    try {
      app.parse(reversed);
    } catch (const CLI::ParseError& e) {
      if (context.rethrow && e.get_exit_code() != 0) throw Error("command line", e.what());
      return app.exit(e);
    }
    // An empty --out would write into the working directory: refused before anything is made.
    for (const Command& c : commands) {
      if (!c.app->parsed()) continue;
      const CLI::Option* out = c.app->get_option_no_throw("--out");
      if (out && out->count() > 0 && out->as<std::string>().empty())
        throw Error("--out", "is empty: name the output folder or file");
    }
    if (globals.threads > 0)
      limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, globals.threads);
    cider::kernel_isa();  // a bad $CIDER_ISA is an error before any work
    for (const Command& c : commands)
      if (c.app->parsed()) return c.run();
  } catch (const std::exception& e) {  // cider::Error names the file and the problem
    if (context.rethrow) throw;
    std::fprintf(stderr, "cider: error: %s\n", e.what());
    return 1;
  }
  return 0;
}

}  // namespace cider::cli
