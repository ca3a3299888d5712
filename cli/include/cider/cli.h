#pragma once
// The cider command line as a function, for the tool's main and the Python module (which runs
// each stage with exactly the tool's options, docs/python.md).
#include <string>
#include <vector>

namespace cider::cli {

struct RunContext {
  // The cider binary Slurm job scripts call (--slurm); empty: this process's executable.
  std::string executable;
  // Throw cider::Error for bad input and failures instead of printing them and returning 1.
  bool rethrow = false;
};

// Runs one command line (the arguments after the program name, e.g. {"fit", "S.bin", "--out",
// "F"}); returns the exit code (0 also for --help and --version, which print and return).
int run(const std::vector<std::string>& args, const RunContext& context = {});

}  // namespace cider::cli
