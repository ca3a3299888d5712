#pragma once
// The file and timing helpers every stage uses. Outputs are written atomically (a
// temporary next to the file, renamed over it), so an interrupted run never leaves a
// half-written file that a resumed run would take for finished work.
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <string_view>

#include "cider/error.h"

namespace cider {

// The whole file; throws cider::Error naming it when it cannot be read.
inline std::string read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw Error(path, "cannot read file");
  std::ostringstream s;
  s << f.rdbuf();
  if (f.bad()) throw Error(path, "read failed");
  return s.str();
}

// Writes `bytes` to path + ".partial" and renames it over `path`; throws cider::Error
// naming the file when it cannot be written (e.g. a full disk).
inline void write_file_atomic(const std::string& path, std::string_view bytes) {
  const std::string tmp = path + ".partial";
  {
    std::ofstream f(tmp, std::ios::binary);
    if (!f) throw Error(path, "cannot write");
    f.write(bytes.data(), std::streamsize(bytes.size()));
    f.close();
    if (!f) throw Error(path, "write failed (disk full?)");
  }
  std::filesystem::rename(tmp, path);
}

// A 64-bit hash as the 16 hex digits the manifests record (config_hash).
inline std::string hex16(uint64_t h) {
  char b[17];
  std::snprintf(b, sizeof b, "%016llx", static_cast<unsigned long long>(h));
  return b;
}

inline double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace cider
