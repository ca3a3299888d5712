#pragma once
// The file and timing helpers every stage uses (docs/reliability.md).
//
// Outputs are written atomically and checked: the bytes go to a temporary next to the file
// through checked POSIX calls (every write, fsync and close), and only then is it renamed
// over the final name, so a full disk or a kill never leaves a damaged file under a finished
// name. Every finished file has a FileRecord (size and content hash) that the stage keeps in
// its manifest, and a resumed run checks the record instead of trusting that a file exists.
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "cider/error.h"

namespace cider {

// The whole file; throws cider::Error naming it when it cannot be read.
std::string read_file(const std::string& path);

// What a finished file must still be: its size and the 64-bit hash of its bytes.
struct FileRecord {
  uint64_t bytes = 0;
  uint64_t hash = 0;
  bool operator==(const FileRecord&) const = default;
  nlohmann::json to_json() const;  // {"bytes": N, "hash": "16 hex digits"}
  // Throws cider::Error(source, ...) when `j` is not such an object.
  static FileRecord from_json(const nlohmann::json& j, const std::string& source);
};
FileRecord record_of(std::string_view bytes);

// Writes `bytes` to a temporary beside `path` and renames it over `path`; throws
// cider::Error naming the file when any write, the flush to disk or the close fails (the
// temporary is removed then). Returns the finished file's record.
FileRecord write_file_atomic(const std::string& path, std::string_view bytes);

// Creates `path` with `bytes` unless it exists, atomically even against other processes doing
// the same (written to `temp`, which must be a name no other process uses, then hard-linked
// into place). Returns false, writing nothing, when `path` existed. Throws as write_file_atomic.
bool create_file_atomic(const std::string& path, std::string_view bytes, const std::string& temp);

// Why the file at `path` is not the one recorded ("" when it is): missing, another size,
// or other content.
std::string file_problem(const std::string& path, const FileRecord& recorded);
// The same for bytes already read (a reader that hashes a file as it reads it).
std::string bytes_problem(std::string_view bytes, const FileRecord& recorded);

// The records of a stage's finished files by name relative to its folder, kept in the
// stage's manifest ("files"). Thread-safe: the writers of a view or a tile add in parallel.
class FileLedger {
 public:
  FileLedger() = default;
  FileLedger(const FileLedger& o) : records_(o.snapshot()) {}
  FileLedger& operator=(const FileLedger& o) {
    auto r = o.snapshot();
    std::lock_guard<std::mutex> g(mutex_);
    records_ = std::move(r);
    return *this;
  }
  // Throws cider::Error(source, ...) on a malformed "files" object.
  static FileLedger from_json(const nlohmann::json& files, const std::string& source);
  nlohmann::json to_json() const;
  void add(const std::string& name, const FileRecord& record);
  void erase(const std::string& name);
  bool has(const std::string& name) const;
  std::optional<FileRecord> find(const std::string& name) const;
  // "" when every name is recorded and on disk as recorded, else what is wrong with the first
  // one that is not ("images/x.exr: missing", "... 100 bytes where 120 were written").
  std::string problem(const std::filesystem::path& dir, const std::vector<std::string>& names) const;

 private:
  std::map<std::string, FileRecord> snapshot() const;
  mutable std::mutex mutex_;
  std::map<std::string, FileRecord> records_;
};

// A fresh temporary name for `path`, unique to this process and call, that write_file_atomic
// and the image writers use (the extension kept, since image writers pick the format by it:
// X.exr -> X.partial-TOKEN-N.exr).
std::filesystem::path partial_path(const std::filesystem::path& path);
// The file a temporary name is of (X.partial-TOKEN-N.ext or X.partial.ext -> X.ext), or none.
std::optional<std::filesystem::path> partial_of(const std::filesystem::path& path);

// A stage that starts over (--force, or its inputs changed) deletes only the files it wrote:
// `owned` says whether a path relative to `dir` is one of the stage's names (a temporary of
// an owned name counts as owned). When `dir` holds anything else, nothing is deleted and
// cider::Error lists what is there (the first ten). Folders emptied of the stage's files are
// removed; other folders, and `dir` itself, stay. Folder locks (FolderLock) are neither.
void remove_owned_files(const std::filesystem::path& dir, const std::function<bool(const std::string&)>& owned,
                        const std::string& what);

// Keeps other cider processes out of a folder while this one writes it: an advisory lock
// (flock) on the empty file DIR/.cider-lock, exclusive for a process that owns the folder (a
// run, a stage, a merge) and shared for a shard (the shards of one stage write disjoint files
// and run together). The kernel drops the lock when the process ends, however it ends, so a
// killed run never leaves its folder locked; the file stays (remove_owned_files keeps it).
class FolderLock {
 public:
  static constexpr const char* kFileName = ".cider-lock";
  // Creates `dir` if needed. Throws cider::Error naming the folder when another process holds
  // the lock in a conflicting mode; `what` (e.g. "cider run") goes into the message. When the
  // holder is left by an exception (a refusal) and `dir` was made here and holds only the lock,
  // the folders made here are removed again: a refused command leaves nothing behind.
  //
  // With `file` (a name in `dir`), the lock is that one output file's, for files no folder lock
  // covers (a samples file a command writes where the user says): DIR/.FILE.cider-lock,
  // exclusive, taken before the command looks at what is there and held until the file is in
  // place, so that a second writer is refused naming the file; removed when released.
  FolderLock(const std::filesystem::path& dir, bool shared, const std::string& what, const std::string& file = "");
  ~FolderLock();
  // The lock of the single file `file` (the constructor's `file` case, in its folder).
  static FolderLock for_file(const std::filesystem::path& file, const std::string& what);
  // Whether a cider process holds `dir`'s lock now (a stage that says it runs, and does).
  static bool held(const std::filesystem::path& dir);
  FolderLock(const FolderLock&) = delete;
  FolderLock& operator=(const FolderLock&) = delete;

 private:
  int fd_ = -1;
  bool file_ = false;  // one file's lock (removed when released), not a folder's
  std::string lock_name_;
  std::filesystem::path path_;
  int exceptions_ = 0;                       // std::uncaught_exceptions() when taken
  std::vector<std::filesystem::path> created_;  // the folders the lock made, outermost first
};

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
