#include "cider/format.h"

#include "cider/error.h"

namespace cider {

const char* tool_version() { return CIDER_VERSION; }

nlohmann::json software_json() { return {{"name", "cider"}, {"version", tool_version()}}; }

std::string format_version_problem(const std::string& name, int version, const std::string& writer, int oldest,
                                   int newest) {
  const std::string reads = oldest == newest ? "version " + std::to_string(newest)
                                             : "versions " + std::to_string(oldest) + " to " + std::to_string(newest);
  const std::string by = writer.empty() ? "" : ", written by cider " + writer;
  const std::string here = "this cider (" + std::string(tool_version()) + ") reads " + name + " " + reads;
  if (version > newest)
    return name + " format_version " + std::to_string(version) + by + ", is newer than " + here +
           ": read it with " + (writer.empty() ? "the newer cider" : "cider " + writer) + " or later";
  return name + " format_version " + std::to_string(version) + by + ", is older than " + here +
         ": make it again with this cider";
}

void check_format(const nlohmann::json& j, const std::string& path, const std::string& name, int oldest, int newest) {
  if (!j.is_object() || !j.contains("format") || j["format"] != name)
    throw Error(path, "field \"format\" is not \"" + name + "\"");
  const nlohmann::json& v = j.value("format_version", nlohmann::json());
  if (!v.is_number_integer()) throw Error(path, "field \"format_version\" is missing or not an integer");
  const int version = v.get<int>();
  if (version >= oldest && version <= newest) return;
  std::string writer;
  if (j.contains("software") && j["software"].is_object() && j["software"].contains("version") &&
      j["software"]["version"].is_string())
    writer = j["software"]["version"].get<std::string>();
  throw Error(path, format_version_problem(name, version, writer, oldest, newest));
}

}  // namespace cider
