#pragma once
// What every file cider writes says about itself: its format's name and version, and the cider
// that wrote it ("software"). A reader refuses a format version it does not read with both
// versions named, so a folder from a newer cider is never half-read by an older one
// (docs/capture-format.md, "Versions").
#include <nlohmann/json.hpp>
#include <string>

namespace cider {

// This build's version (the CMake project version), as `cider --version` prints it.
const char* tool_version();
// {"name": "cider", "version": tool_version()}: the "software" field of every output.
nlohmann::json software_json();
// Throws cider::Error(path, ...) unless j is an object whose "format" is `name` and whose
// "format_version" is in [oldest, newest]; a newer version's message names the cider that
// wrote the file (its "software" field) and this one.
void check_format(const nlohmann::json& j, const std::string& path, const std::string& name, int oldest, int newest);
// The message for a file in format version `version` that this cider does not read (written
// by `writer`, "" when unknown): what check_format throws, for binary formats' readers.
std::string format_version_problem(const std::string& name, int version, const std::string& writer, int oldest,
                                   int newest);

}  // namespace cider
