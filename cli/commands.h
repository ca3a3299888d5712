#pragma once
// The cider subcommands. Each add_* function adds one subcommand to its parent, binds the
// options straight into the stage library's option structs, and returns what runs when the
// subcommand was given; main only parses and dispatches.
#include <CLI/CLI.hpp>
#include <functional>
#include <string>
#include <vector>

namespace cider::cli {

struct Command {
  CLI::App* app = nullptr;
  std::function<int()> run;  // returns the exit code; throws cider::Error on bad input
};

// Process-wide options, read by the commands after parsing.
struct Globals {
  int threads = 0;  // 0: all cores
  int used_threads() const;
  std::vector<std::string> args;  // the command line after the program name (Slurm job scripts)
  std::string executable;         // the cider binary those scripts call
};

// A whole number in [lo, hi] (hi = UINT64_MAX: >= lo); the refusal names the value and adds hint.
CLI::Validator whole_number(uint64_t lo, uint64_t hi, const std::string& hint);
// A seed: a whole number >= 0 (a negative one would wrap to a huge unsigned seed).
const CLI::Validator& seed_check();

Command add_render(CLI::App& app);
Command add_bench_render(CLI::App& bench, const Globals& g);
Command add_calibrate(CLI::App& app);
Command add_resample(CLI::App& app);
Command add_fit(CLI::App& app);
Command add_methods(CLI::App& app);
Command add_samples_synth(CLI::App& samples);
Command add_bench_fit(CLI::App& bench);
Command add_eval(CLI::App& app);
Command add_refine(CLI::App& app);
Command add_run(CLI::App& app, const Globals& g);
Command add_sweep(CLI::App& app, const Globals& g);

}  // namespace cider::cli
