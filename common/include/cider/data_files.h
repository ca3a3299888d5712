#pragma once
// Where cider's bundled data lives (the scenes and rigs, the sweep files, the plotting script),
// so the tool works from any directory, installed or in its build tree (docs/install.md).
#include <filesystem>
#include <string>

namespace cider {

// The data folder (it holds scenes/rig_default.json), searched in this order:
//   1. $CIDER_DATA_DIR, when set (an error if it is not a data folder);
//   2. the source tree, for binaries in the build tree they were built in;
//   3. PREFIX/share/cider for the binary holding cider's code up to 4 folders below PREFIX
//      (bin/cider, lib/python3/dist-packages/cider/...), so an install can be moved;
//   4. the install prefix's share/cider it was configured for.
// Throws cider::Error naming what was tried when none holds the data. Found once per process.
const std::filesystem::path& data_dir();
// The cider tool that belongs with the binary holding this code (what the Python module's
// --slurm job scripts call): BUILD/cider in the build tree, else PREFIX/bin/cider for the
// first of the prefixes data_dir() tries that has one, else the configured prefix's.
std::string tool_executable();
// data_dir() / relative, which must exist (else cider::Error naming it and the data folder).
std::string bundled_file(const std::string& relative);
// `rig`, or the bundled default rig (scenes/rig_default.json) when `rig` is empty.
std::string rig_or_default(const std::string& rig);

}  // namespace cider
