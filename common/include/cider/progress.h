#pragma once
// The progress of a long stage, one helper for all: on a terminal a live line
// ("\r[fit] tile 12/100  12%  3.1 tiles/s  40 s elapsed, ~107 s left"); into a file or a pipe
// (a batch job's log) the same as plain lines, at 1% (the first estimate of the cost), at every
// tenth and at the end. Thread-safe: workers of a parallel loop may call update.
#include <chrono>
#include <cstdio>
#include <mutex>
#include <string>

namespace cider {

class Progress {
 public:
  // `stage` and `unit` name the line ("fit", "tile"); `total` items are to be done now, after
  // `done_before` done by an earlier run (counted in the line, not in the rate). Disabled, it
  // prints nothing. The line goes to stderr, live when stderr is a terminal.
  Progress(std::string stage, std::string unit, size_t total, bool enabled, size_t done_before = 0);
  // The same into `out`, live or as plain lines (tests).
  Progress(std::string stage, std::string unit, size_t total, bool enabled, size_t done_before, std::FILE* out,
           bool live);
  ~Progress() { finish(); }
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;
  // `done` of the `total` items finished (a fraction counts: a view part-rendered).
  void update(double done);
  // Ends the line: a live line gets its newline, plain lines their last one at 100%. Once.
  void finish();

 private:
  void print(double done, bool live_line);
  std::string stage_, unit_;
  double total_, before_;
  bool enabled_, live_, finished_ = false;
  std::FILE* out_;
  double next_plain_;  // the fraction at which the next plain line is due
  double last_ = 0;
  std::chrono::steady_clock::time_point t0_;
  std::mutex mu_;
};

}  // namespace cider
