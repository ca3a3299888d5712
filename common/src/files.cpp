#include "cider/files.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstring>
#include <exception>
#include <fstream>
#include <random>
#include <regex>
#include <sstream>

#include "cider/rng.h"

namespace cider {
namespace fs = std::filesystem;

std::string read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw Error(path, "cannot read file");
  std::ostringstream s;
  s << f.rdbuf();
  if (f.bad()) throw Error(path, "read failed");
  return s.str();
}

nlohmann::json FileRecord::to_json() const { return {{"bytes", bytes}, {"hash", hex16(hash)}}; }

FileRecord FileRecord::from_json(const nlohmann::json& j, const std::string& source) {
  if (!j.is_object() || !j.contains("bytes") || !j["bytes"].is_number_unsigned() || !j.contains("hash") ||
      !j["hash"].is_string() || j["hash"].get<std::string>().size() != 16)
    throw Error(source, "a file record must be {\"bytes\": N, \"hash\": \"16 hex digits\"}");
  FileRecord r;
  r.bytes = j["bytes"].get<uint64_t>();
  const std::string h = j["hash"].get<std::string>();
  char* end = nullptr;
  r.hash = std::strtoull(h.c_str(), &end, 16);
  if (end != h.c_str() + 16) throw Error(source, "file record hash \"" + h + "\" is not 16 hex digits");
  return r;
}

FileRecord record_of(std::string_view bytes) { return {bytes.size(), hash_bytes(bytes)}; }

fs::path partial_path(const fs::path& p) {
  // Unique per process (a random token) and per call: two writers of one file never share a
  // temporary, so each moves a whole file of its own into place.
  static const std::string token = [] {
    std::random_device rd;
    return hex16((uint64_t(rd()) << 32) ^ uint64_t(rd()) ^ (uint64_t(::getpid()) << 16));
  }();
  static std::atomic<uint64_t> counter{0};
  return p.parent_path() /
         (p.stem().string() + ".partial-" + token + "-" + std::to_string(++counter) + p.extension().string());
}

std::optional<fs::path> partial_of(const fs::path& rel) {
  static const std::regex kTemp("(.+)\\.partial(-[0-9a-f]{16}-[0-9]+)?");
  std::smatch m;
  const std::string stem = rel.stem().string();
  if (!std::regex_match(stem, m, kTemp)) return std::nullopt;
  return rel.parent_path() / (m[1].str() + rel.extension().string());
}

namespace {
// Writes `bytes` to `tmp` and flushes it to disk; throws naming `path` (tmp removed).
void write_flushed(const std::string& tmp, const std::string& path, std::string_view bytes) {
  auto fail = [&](const char* what, int err) {
    ::unlink(tmp.c_str());
    throw Error(path, std::string(what) + ": " + std::strerror(err) + (err == ENOSPC ? " (disk full)" : ""));
  };
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw Error(path, std::string("cannot create ") + tmp + ": " + std::strerror(errno));
  size_t done = 0;
  while (done < bytes.size()) {
    ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      int err = n < 0 ? errno : EIO;
      ::close(fd);
      fail("write failed", err);
    }
    done += size_t(n);
  }
  // fsync: a write the kernel could not put on disk is reported here or at close, not later.
  if (::fsync(fd) != 0) {
    int err = errno;
    ::close(fd);
    fail("flush to disk failed", err);
  }
  if (::close(fd) != 0) fail("close failed", errno);
}
}  // namespace

FileRecord write_file_atomic(const std::string& path, std::string_view bytes) {
  const std::string tmp = partial_path(path).string();
  write_flushed(tmp, path, bytes);
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    ::unlink(tmp.c_str());
    throw Error(path, "cannot move the finished file into place: " + ec.message());
  }
  return record_of(bytes);
}

bool create_file_atomic(const std::string& path, std::string_view bytes, const std::string& temp) {
  if (fs::exists(path)) return false;
  write_flushed(temp, path, bytes);
  const int r = ::link(temp.c_str(), path.c_str());
  const int err = errno;
  ::unlink(temp.c_str());
  if (r == 0) return true;
  if (err == EEXIST) return false;
  throw Error(path, std::string("cannot move the finished file into place: ") + std::strerror(err));
}

std::string bytes_problem(std::string_view bytes, const FileRecord& recorded) {
  if (bytes.size() != recorded.bytes)
    return std::to_string(bytes.size()) + " bytes where " + std::to_string(recorded.bytes) + " were written";
  if (hash_bytes(bytes) != recorded.hash) return "content differs from what was written (damaged)";
  return "";
}

std::string file_problem(const std::string& path, const FileRecord& recorded) {
  std::error_code ec;
  const uintmax_t size = fs::file_size(path, ec);
  if (ec) return "missing";
  if (size != recorded.bytes)  // without reading it
    return std::to_string(size) + " bytes where " + std::to_string(recorded.bytes) + " were written";
  try {
    return bytes_problem(read_file(path), recorded);
  } catch (const Error&) {
    return "unreadable";
  }
}

FileLedger FileLedger::from_json(const nlohmann::json& files, const std::string& source) {
  FileLedger l;
  if (!files.is_object()) throw Error(source, "field \"files\" must be an object of file records");
  for (const auto& [name, rec] : files.items()) l.records_[name] = FileRecord::from_json(rec, source + ": files." + name);
  return l;
}

nlohmann::json FileLedger::to_json() const {
  nlohmann::json j = nlohmann::json::object();
  for (const auto& [name, rec] : snapshot()) j[name] = rec.to_json();
  return j;
}

std::map<std::string, FileRecord> FileLedger::snapshot() const {
  std::lock_guard<std::mutex> g(mutex_);
  return records_;
}

void FileLedger::add(const std::string& name, const FileRecord& record) {
  std::lock_guard<std::mutex> g(mutex_);
  records_[name] = record;
}

void FileLedger::erase(const std::string& name) {
  std::lock_guard<std::mutex> g(mutex_);
  records_.erase(name);
}

bool FileLedger::has(const std::string& name) const {
  std::lock_guard<std::mutex> g(mutex_);
  return records_.count(name) != 0;
}

std::optional<FileRecord> FileLedger::find(const std::string& name) const {
  std::lock_guard<std::mutex> g(mutex_);
  auto it = records_.find(name);
  return it == records_.end() ? std::nullopt : std::optional<FileRecord>(it->second);
}

std::string FileLedger::problem(const fs::path& dir, const std::vector<std::string>& names) const {
  for (const std::string& name : names) {
    FileRecord rec;
    {
      std::lock_guard<std::mutex> g(mutex_);
      auto it = records_.find(name);
      if (it == records_.end()) return name + ": " + (fs::exists(dir / name) ? "not recorded as finished" : "missing");
      rec = it->second;
    }
    const std::string p = file_problem((dir / name).string(), rec);
    if (!p.empty()) return name + ": " + p;
  }
  return "";
}

void remove_owned_files(const fs::path& dir, const std::function<bool(const std::string&)>& owned,
                        const std::string& what) {
  if (!fs::exists(dir)) return;
  auto is_owned = [&](const fs::path& rel) {
    if (owned(rel.generic_string())) return true;
    // A temporary of an owned name: X.partial-TOKEN-N.ext (or X.partial.ext) -> X.ext.
    const std::optional<fs::path> of = partial_of(rel);
    return of && owned(of->generic_string());
  };
  std::vector<fs::path> mine, foreign;
  for (auto it = fs::recursive_directory_iterator(dir); it != fs::recursive_directory_iterator(); ++it) {
    const fs::path rel = fs::relative(it->path(), dir);
    if (rel.filename().string().ends_with(FolderLock::kFileName)) continue;  // a lock another process may hold
    if (!it->is_directory() || it->is_symlink()) (is_owned(rel) ? mine : foreign).push_back(rel);
  }
  if (!foreign.empty()) {
    std::sort(foreign.begin(), foreign.end());
    std::string list;
    for (size_t i = 0; i < foreign.size() && i < 10; ++i) list += (i ? ", " : "") + foreign[i].generic_string();
    if (foreign.size() > 10) list += ", ... (" + std::to_string(foreign.size()) + " in all)";
    throw Error(dir.string(), "holds files that are not " + what + "'s own (" + list +
                                  "); nothing was deleted: move them away or choose another folder");
  }
  // Folders emptied of the stage's files go too (deepest first); a folder that held none of
  // them (a user's, even an empty one) stays.
  std::vector<fs::path> emptied;
  for (const fs::path& rel : mine) {
    fs::remove(dir / rel);
    for (fs::path p = rel.parent_path(); !p.empty(); p = p.parent_path()) emptied.push_back(p);
  }
  std::sort(emptied.begin(), emptied.end(), [](const fs::path& a, const fs::path& b) { return a.string() > b.string(); });
  emptied.erase(std::unique(emptied.begin(), emptied.end()), emptied.end());
  std::error_code ec;
  for (const fs::path& d : emptied)
    if (fs::is_empty(dir / d, ec)) fs::remove(dir / d, ec);
}

namespace {
// flock without blocking, retried on EINTR: 0, or the errno (EWOULDBLOCK: another holder).
int try_flock(int fd, int mode) {
  int r;
  do r = ::flock(fd, mode | LOCK_NB);
  while (r != 0 && errno == EINTR);
  return r == 0 ? 0 : errno;
}
}  // namespace

FolderLock::FolderLock(const fs::path& dir, bool shared, const std::string& what, const std::string& file)
    : exceptions_(std::uncaught_exceptions()) {
  std::error_code ec;
  // The folders this lock creates, outermost first: a stage refused before it wrote anything
  // removes them again (the destructor), so a refusal leaves nothing behind.
  for (fs::path p = fs::absolute(dir, ec).lexically_normal(); !p.empty() && !fs::exists(p, ec); p = p.parent_path()) {
    created_.insert(created_.begin(), p);
    if (p == p.parent_path()) break;
  }
  fs::create_directories(dir, ec);
  lock_name_ = file.empty() ? std::string(kFileName) : "." + file + kFileName;
  const fs::path path = dir / lock_name_;
  path_ = path;
  file_ = !file.empty();
  int err = 0;
  for (;;) {
    fd_ = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd_ < 0) throw Error(path.string(), std::string("cannot open the lock: ") + std::strerror(errno));
    if ((err = try_flock(fd_, shared ? LOCK_SH : LOCK_EX)) != 0) break;
    // A file's lock is removed by its holder when it ends: locked after that, the name may
    // already be another lock's, so it counts only if it is still the file under that name.
    struct stat held {}, named {};
    if (!file_ || (::fstat(fd_, &held) == 0 && ::stat(path.c_str(), &named) == 0 && held.st_ino == named.st_ino &&
                   held.st_dev == named.st_dev))
      return;
    ::close(fd_);
  }
  ::close(fd_);
  fd_ = -1;
  if (err != EWOULDBLOCK)
    throw Error(path.string(), std::string("cannot take the lock: ") + std::strerror(err));
  if (!file.empty())
    throw Error((dir / file).string(), "is being written by another cider process (it holds " + lock_name_ + "); " + what +
                                           " would write it too: wait for that process to end, stop it, or choose another file");
  throw Error(dir.string(), "is in use by another cider process (" +
                                std::string(shared ? "a run or a merge" : "a run, a merge or a shard") +
                                " holds " + kFileName + "); " + what +
                                " would write into it too: wait for that process to end, stop it, or choose another folder");
}

FolderLock FolderLock::for_file(const fs::path& file, const std::string& what) {
  return FolderLock(file.has_parent_path() ? file.parent_path() : fs::path("."), false, what, file.filename().string());
}

bool FolderLock::held(const fs::path& dir) {
  const int fd = ::open((dir / kFileName).c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return false;
  const bool busy = try_flock(fd, LOCK_SH) == EWOULDBLOCK;
  ::close(fd);
  return busy;
}

FolderLock::~FolderLock() {
  if (fd_ < 0) return;
  // Unwinding a refusal out of a folder this lock made, that holds nothing but the lock: the
  // folders go (innermost first) with the lock file, before the lock is released.
  if (std::uncaught_exceptions() > exceptions_ && !created_.empty()) {
    std::error_code ec;
    const fs::path dir = created_.back();
    bool only_lock = true;
    for (const auto& e : fs::directory_iterator(dir, ec)) only_lock = only_lock && e.path().filename() == lock_name_;
    if (!ec && only_lock) {
      fs::remove(dir / lock_name_, ec);
      for (auto it = created_.rbegin(); it != created_.rend() && fs::is_empty(*it, ec); ++it) fs::remove(*it, ec);
    }
  }
  if (file_) ::unlink(path_.c_str());  // a file's lock leaves nothing beside it
  ::close(fd_);  // closing the descriptor releases the lock
}

}  // namespace cider
