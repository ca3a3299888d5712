#include "cider/data_files.h"

#include <dlfcn.h>

#include <cstdlib>
#include <vector>

#include "cider/error.h"

namespace fs = std::filesystem;

namespace cider {
namespace {

bool is_data_folder(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p / "scenes" / "rig_default.json", ec);
}

// The file this code was loaded from: the executable, or a shared object (the Python module).
fs::path binary_holding_this_code() {
  Dl_info info{};
  if (dladdr(reinterpret_cast<void*>(&is_data_folder), &info) == 0 || !info.dli_fname) return {};
  std::error_code ec;
  fs::path p = fs::canonical(info.dli_fname, ec);
  return ec ? fs::path(info.dli_fname) : p;
}

bool is_within(const fs::path& file, const fs::path& folder) {
  std::error_code ec;
  const fs::path f = fs::weakly_canonical(folder, ec);
  if (ec || f.empty()) return false;
  const fs::path rel = file.lexically_relative(f);
  return !rel.empty() && *rel.begin() != "..";
}

// The prefixes an install of the binary at `binary` may sit under: PREFIX/bin/cider and
// PREFIX/lib/python3/dist-packages/cider/_cider*.so put PREFIX 1 or 4 folders up.
std::vector<fs::path> candidate_prefixes(const fs::path& binary) {
  std::vector<fs::path> out;
  fs::path up = binary.parent_path();
  for (int level = 0; level < 4 && !binary.empty(); ++level, up = up.parent_path()) out.push_back(up.parent_path());
  return out;
}

fs::path find_data_dir() {
  if (const char* env = std::getenv("CIDER_DATA_DIR"); env && *env) {
    if (!is_data_folder(env))
      throw Error(std::string("CIDER_DATA_DIR=") + env, "not a cider data folder (it has no scenes/rig_default.json)");
    fs::path dir = fs::absolute(env).lexically_normal();
    if (dir.filename().empty()) dir = dir.parent_path();  // no trailing separator
    return dir;
  }
  const fs::path binary = binary_holding_this_code();
  std::string tried;
  if (is_within(binary, CIDER_BUILD_DIR) && is_data_folder(CIDER_SOURCE_DIR)) return CIDER_SOURCE_DIR;
  for (const fs::path& prefix : candidate_prefixes(binary)) {
    const fs::path candidate = prefix / "share" / "cider";
    if (is_data_folder(candidate)) return candidate;
    tried += candidate.string() + ", ";
  }
  if (is_data_folder(CIDER_INSTALL_DATADIR)) return CIDER_INSTALL_DATADIR;
  tried += std::string(CIDER_INSTALL_DATADIR) + ", " + CIDER_SOURCE_DIR;
  throw Error("cider data folder",
              "not found (tried " + tried + "): install cider (cmake --install) or set CIDER_DATA_DIR to the folder "
              "holding scenes/rig_default.json");
}

}  // namespace

const fs::path& data_dir() {
  static const fs::path dir = find_data_dir();  // thread-safe; a throw leaves it to the next call
  return dir;
}

std::string tool_executable() {
  const fs::path binary = binary_holding_this_code();
  if (is_within(binary, CIDER_BUILD_DIR)) return (fs::path(CIDER_BUILD_DIR) / "cider").string();
  std::error_code ec;
  for (const fs::path& prefix : candidate_prefixes(binary))
    if (fs::is_regular_file(prefix / "bin" / "cider", ec)) return (prefix / "bin" / "cider").string();
  return CIDER_INSTALL_BINDIR "/cider";
}

std::string bundled_file(const std::string& relative) {
  const fs::path p = data_dir() / relative;
  std::error_code ec;
  if (!fs::exists(p, ec)) throw Error(p.string(), "bundled data file missing from the data folder " + data_dir().string());
  return p.string();
}

std::string rig_or_default(const std::string& rig) { return rig.empty() ? bundled_file("scenes/rig_default.json") : rig; }

}  // namespace cider
