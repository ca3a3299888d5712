#pragma once
// One exception type for every user-facing failure: it always names the file (or the
// option) and the problem, so the CLI can print it as a single line and exit non-zero.
#include <cstdio>
#include <stdexcept>
#include <string>

namespace cider {

class Error : public std::runtime_error {
 public:
  Error(std::string source, const std::string& problem)
      : std::runtime_error(source.empty() ? problem : source + ": " + problem),
        source_(std::move(source)) {}
  const std::string& source() const { return source_; }

 private:
  std::string source_;
};

// A number as a person would write it in a message (%g: 0.5, 1e+05, not 0.500000).
inline std::string fmt(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", x);
  return buf;
}

}  // namespace cider
