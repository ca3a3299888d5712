#pragma once
// One of N shards of a stage's work items (tiles, views, grid points): item i belongs to
// shard i mod N. Written "I/N" on the command line (0 <= I < N, as Slurm's array task ids).
#include <cstddef>
#include <filesystem>
#include <string>
#include <vector>

namespace cider {

struct Shard {
  size_t index = 0, count = 1;
  bool whole() const { return count == 1; }
  bool covers(size_t item) const { return item % count == index; }
  std::string to_string() const { return std::to_string(index) + "/" + std::to_string(count); }
  // Throws cider::Error(source, ...) unless text is "I/N" with 0 <= I < N.
  static Shard parse(const std::string& text, const std::string& source);
  // The file name of this shard's record of `stage`: "STAGE_I_of_N.json".
  std::string record_name(const std::string& stage) const;
};

// The shard records of `stage` in `dir` (STAGE_I_of_N.json, no temporaries), in name order.
std::vector<std::filesystem::path> shard_record_files(const std::filesystem::path& dir, const std::string& stage);

// This process's peak resident memory so far, MB (getrusage): what a shard records, so that
// a batch system's memory request can be set from a run (docs/pipeline.md).
double peak_memory_mb();

}  // namespace cider
