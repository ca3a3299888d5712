#include "cider/progress.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>

namespace cider {

Progress::Progress(std::string stage, std::string unit, size_t total, bool enabled, size_t done_before)
    : Progress(std::move(stage), std::move(unit), total, enabled, done_before, stderr, isatty(fileno(stderr)) != 0) {}

Progress::Progress(std::string stage, std::string unit, size_t total, bool enabled, size_t done_before, std::FILE* out,
                   bool live)
    : stage_(std::move(stage)), unit_(std::move(unit)), total_(double(total)), before_(double(done_before)),
      enabled_(enabled && total > 0), live_(live), out_(out), next_plain_(0.01), t0_(std::chrono::steady_clock::now()) {}

void Progress::print(double done, bool live_line) {
  const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  const double frac = std::clamp(done / total_, 0.0, 1.0);
  const double rate = el > 0 ? done / el : 0;
  const double left = done > 0 ? el / done * (total_ - done) : 0;
  std::fprintf(out_, "%s[%s] %s %.0f/%.0f  %3.0f%%  %.3g %ss/s  %.0f s elapsed, ~%.0f s left%s", live_line ? "\r" : "",
               stage_.c_str(), unit_.c_str(), std::floor(before_ + done), before_ + total_, 100 * frac, rate,
               unit_.c_str(), el, left, live_line ? "   " : "\n");
  std::fflush(out_);
}

void Progress::update(double done) {
  if (!enabled_) return;
  std::lock_guard<std::mutex> lock(mu_);
  if (finished_) return;
  last_ = std::max(last_, done);
  if (live_) return print(last_, true);
  const double frac = last_ / total_;
  if (frac + 1e-12 < next_plain_ || frac >= 1) return;  // the last line comes from finish
  print(last_, false);
  next_plain_ = std::floor(frac * 10 + 1e-9) / 10 + 0.1;  // the next tenth above this one
}

void Progress::finish() {
  if (!enabled_) return;
  std::lock_guard<std::mutex> lock(mu_);
  if (finished_) return;
  finished_ = true;
  if (live_) {
    std::fprintf(out_, "\n");
    std::fflush(out_);
  } else if (last_ > 0) {
    print(last_, false);
  }
}

}  // namespace cider
