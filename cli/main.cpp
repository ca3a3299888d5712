// cider: the command-line front end. Each subcommand (commands.h) parses options into a stage
// library's option struct and calls that library; all the work lives in the libraries.
#include <tbb/global_control.h>
#include <tbb/info.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <exception>
#include <memory>

#include "cider/data_files.h"
#include "cider/error.h"
#include "commands.h"

namespace cider::cli {
int Globals::used_threads() const { return threads > 0 ? threads : tbb::info::default_concurrency(); }
}  // namespace cider::cli

int main(int argc, char** argv) {
  using namespace cider::cli;
  CLI::App app{"cider: synthetic reflectance-measurement rig, recovery and scoring"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string("cider ") + CIDER_VERSION);
  app.add_flag_callback(
      "--data-dir",
      [] {
        try {
          std::printf("%s\n", cider::data_dir().c_str());
        } catch (const std::exception& e) {
          std::fprintf(stderr, "cider: error: %s\n", e.what());
          throw CLI::RuntimeError(1);
        }
        throw CLI::Success();
      },
      "print the folder of the bundled scenes, rigs and sweeps ($CIDER_DATA_DIR overrides it) and exit");
  Globals globals;
  globals.args.assign(argv + 1, argv + argc);
  app.add_option("--threads", globals.threads, "worker threads (default: all cores); results do not depend on it");

  std::vector<Command> commands{add_render(app), add_calibrate(app), add_resample(app), add_fit(app),
                                add_methods(app), add_eval(app),     add_run(app, globals), add_sweep(app, globals)};
  CLI::App* samples = app.add_subcommand("samples", "samples-file tools");
  samples->require_subcommand(1);
  commands.push_back(add_samples_synth(*samples));
  CLI::App* bench = app.add_subcommand("bench", "benchmarks (print a table)");
  bench->require_subcommand(1);
  commands.push_back(add_bench_fit(*bench));
  commands.push_back(add_bench_render(*bench, globals));

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  std::unique_ptr<tbb::global_control> limit;
  if (globals.threads > 0)
    limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, globals.threads);
  try {
    for (const Command& c : commands)
      if (c.app->parsed()) return c.run();
  } catch (const std::exception& e) {  // cider::Error names the file and the problem
    std::fprintf(stderr, "cider: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
