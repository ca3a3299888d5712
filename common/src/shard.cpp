#include "cider/shard.h"

#include <sys/resource.h>

#include <algorithm>
#include <charconv>

#include "cider/error.h"

namespace cider {

Shard Shard::parse(const std::string& text, const std::string& source) {
  const size_t slash = text.find('/');
  Shard s;
  auto number = [&](const std::string& part, size_t& out) {
    const char* end = part.data() + part.size();
    auto [p, ec] = std::from_chars(part.data(), end, out);
    return !part.empty() && ec == std::errc() && p == end;
  };
  if (slash == std::string::npos || !number(text.substr(0, slash), s.index) || !number(text.substr(slash + 1), s.count) ||
      s.count < 1 || s.index >= s.count)
    throw Error(source, "\"" + text + "\" is not a shard I/N with 0 <= I < N (e.g. 0/4 for the first of four)");
  return s;
}

std::string Shard::record_name(const std::string& stage) const {
  return stage + "_" + std::to_string(index) + "_of_" + std::to_string(count) + ".json";
}

std::vector<std::filesystem::path> shard_record_files(const std::filesystem::path& dir, const std::string& stage) {
  std::vector<std::filesystem::path> paths;
  if (!std::filesystem::is_directory(dir)) return paths;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    const std::string name = e.path().filename().string();
    if (e.is_regular_file() && name.starts_with(stage + "_") && name.ends_with(".json") &&
        name.find(".partial") == std::string::npos)  // temporaries: X.partial.json
      paths.push_back(e.path());
  }
  std::sort(paths.begin(), paths.end());
  return paths;
}

double peak_memory_mb() {
  rusage u{};
  if (getrusage(RUSAGE_SELF, &u) != 0) return 0;
  return double(u.ru_maxrss) / 1024;  // Linux: kilobytes
}

}  // namespace cider
