// Faults a user meets, through the real `cider` tool: a full disk, files damaged from outside,
// kills at random points, --force next to the user's own files (docs/reliability.md). Each
// ends in a clear error or in an output identical to an uninterrupted run.
#include <sys/mount.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <chrono>
#include <random>
#include <sstream>

#include "cider/files.h"
#include "cider/format.h"
#include "cider/progress.h"
#include "cider/fit/samples_file.h"
#include "cider/fit/surface.h"
#include "cider/capture.h"
#include "test_util.h"

namespace cider {
namespace {
namespace fs = std::filesystem;
using nlohmann::json;

struct Result {
  int code = -1;
  std::string out;  // stdout and stderr
};

// Runs `cider ARGS` through the shell (PREFIX before it: ulimit, timeout).
Result cider(const std::string& args, const std::string& prefix = "") {
  const std::string cmd = prefix + " " + CIDER_EXE + " --threads 2 " + args + " 2>&1";
  Result r;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) return r;
  char buf[4096];
  for (size_t n; (n = std::fread(buf, 1, sizeof buf, p)) > 0;) r.out.append(buf, n);
  const int status = ::pclose(p);
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return r;
}

// The tiny rig at 64 x 48 without the calibration session, written into dir.
fs::path tiny_rig(const fs::path& dir) {
  json j = test::tiny_rig_json(64, 48);
  j.erase("calibration_target");
  const fs::path p = dir / "rig.json";
  std::ofstream(p) << j.dump(2);
  return p;
}

// Every regular file under dir by relative path, with its bytes.
std::map<std::string, std::string> files_of(const fs::path& dir) {
  std::map<std::string, std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file()) out[fs::relative(e.path(), dir).generic_string()] = read_file(e.path().string());
  return out;
}

// The capture's images and truth layers (the manifest differs in its timings).
std::map<std::string, std::string> images_of(const fs::path& dir) {
  std::map<std::string, std::string> out;
  for (auto& [name, bytes] : files_of(dir))
    if (name.starts_with("images/") || name.starts_with("truth/")) out[name] = bytes;
  return out;
}

void flip_byte(const fs::path& p, size_t at) {
  std::string b = read_file(p.string());
  b[at] = char(b[at] ^ 0x10);
  std::ofstream(p, std::ios::binary) << b;
}

struct Reference {
  fs::path dir, rig, capture;
};

Reference rendered(const std::string& name) {
  Reference r;
  r.dir = test::temp_dir(name);
  r.rig = tiny_rig(r.dir);
  r.capture = r.dir / "reference";
  Result ok = cider("render scenes/figurine.gltf --quiet --rig " + r.rig.string() + " --out " + r.capture.string());
  EXPECT_EQ(ok.code, 0) << ok.out;
  return r;
}

// Disk full while rendering: every image under its final name is complete (byte-identical to
// an uninterrupted render), the run fails naming the file, and after space is freed
// --resume completes the capture identically.
TEST(Reliability, RenderOnAFullDiskLeavesNoDamagedImageAndResumes) {
  Reference ref = rendered("fulldisk");
  const auto expect = images_of(ref.capture);
  // Room for the scene copy and the manifest, and for about half the images.
  uintmax_t room = 0;
  for (auto& [n, b] : files_of(ref.capture)) {
    const uintmax_t pages = (b.size() + 4095) / 4096 * 4096;
    room += n == "manifest.json" ? 3 * pages : expect.count(n) ? pages / 2 : pages;
  }
  const fs::path mnt = ref.dir / "small_disk", cap = mnt / "capture";
  fs::create_directories(mnt);
  // A small tmpfs holding about half the capture: writes fail with ENOSPC part way.
  const std::string size = "size=" + std::to_string(room / 4096 * 4096);
  if (::mount("tmpfs", mnt.c_str(), "tmpfs", 0, size.c_str()) != 0)
    GTEST_SKIP() << "mounting a small tmpfs needs root (CAP_SYS_ADMIN): " << std::strerror(errno);
  Result full = cider("render scenes/figurine.gltf --quiet --rig " + ref.rig.string() + " --out " + cap.string());
  EXPECT_NE(full.code, 0) << full.out;
  EXPECT_NE(full.out.find("No space left on device (disk full)"), std::string::npos) << full.out;
  EXPECT_NE(full.out.find(cap.string()), std::string::npos) << "the error names the file: " << full.out;
  size_t finished = 0;
  for (auto& [name, bytes] : files_of(cap)) {
    EXPECT_EQ(name.find(".partial"), std::string::npos) << name << " (a temporary left behind)";
    if (!expect.count(name)) continue;
    EXPECT_TRUE(bytes == expect.at(name)) << name << " is under its final name but not the finished image";
    ++finished;
  }
  EXPECT_LT(finished, expect.size());
  // Space freed: the folder moves to a disk with room, and the capture is resumed.
  const fs::path moved = ref.dir / "moved";
  fs::copy(cap, moved, fs::copy_options::recursive);
  ASSERT_EQ(::umount(mnt.c_str()), 0);
  Result resumed = cider("render scenes/figurine.gltf --quiet --resume --rig " + ref.rig.string() + " --out " + moved.string());
  ASSERT_EQ(resumed.code, 0) << resumed.out;
  EXPECT_TRUE(images_of(moved) == expect);
  EXPECT_EQ(load_manifest(moved.string())["status"], "complete");
}

// Damage from outside (a truncated image, a flipped bit in another view): --resume checks the
// manifest's records, says which views it renders again, and the result equals the original.
TEST(Reliability, RenderResumeRedoesDamagedViews) {
  Reference ref = rendered("damaged_capture");
  const auto expect = images_of(ref.capture);
  const fs::path cap = ref.dir / "damaged";
  fs::copy(ref.capture, cap, fs::copy_options::recursive);
  fs::resize_file(cap / "images/t00_c01_a00_l02.exr", fs::file_size(cap / "images/t00_c01_a00_l02.exr") / 2);
  flip_byte(cap / "images/t01_c00_a00_l01.exr", fs::file_size(cap / "images/t01_c00_a00_l01.exr") / 2);
  Result r = cider("render scenes/figurine.gltf --quiet --resume --rig " + ref.rig.string() + " --out " + cap.string());
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("view 1 is rendered again: images/t00_c01_a00_l02.exr"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("view 2 is rendered again: images/t01_c00_a00_l01.exr: content differs"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("2 views rendered (2 already done)"), std::string::npos) << r.out;
  EXPECT_TRUE(images_of(cap) == expect);
  const json m = load_manifest(cap.string());
  EXPECT_EQ(m["timings_s"]["views_rendered_again"].size(), 2u);
}

// --force replaces a capture of other settings but deletes only cider's own files: next to a
// file of the user's it refuses, lists it and deletes nothing.
TEST(Reliability, RenderForceDeletesOnlyItsOwnFiles) {
  Reference ref = rendered("force_capture");
  std::ofstream(ref.capture / "notes.txt") << "my notes";
  fs::copy_file(ref.capture / "images/t00_c00_a00_l00.exr", ref.capture / "images/mine.exr");
  // Beside the scene's copies (which the manifest lists) a user's file is the user's.
  ASSERT_TRUE(fs::is_directory(ref.capture / "scene"));
  std::ofstream(ref.capture / "scene/my_model.blend") << "a user's model";
  const bool calibration_scene = fs::is_directory(ref.capture / "calibration/scene");
  if (calibration_scene) std::ofstream(ref.capture / "calibration/scene/mine.txt") << "a user's note";
  const auto before = files_of(ref.capture);
  const std::string args = "render scenes/figurine.gltf --quiet --force --spp 2 --rig " + ref.rig.string() + " --out " +
                           ref.capture.string();
  Result refused = cider(args);
  EXPECT_EQ(refused.code, 1) << refused.out;
  EXPECT_NE(refused.out.find("images/mine.exr, notes.txt, scene/my_model.blend"), std::string::npos) << refused.out;
  if (calibration_scene) {
    EXPECT_NE(refused.out.find("calibration/scene/mine.txt"), std::string::npos) << refused.out;
  }
  EXPECT_NE(refused.out.find("nothing was deleted"), std::string::npos) << refused.out;
  EXPECT_TRUE(files_of(ref.capture) == before);
  fs::remove(ref.capture / "notes.txt");
  fs::remove(ref.capture / "images/mine.exr");
  fs::remove(ref.capture / "scene/my_model.blend");
  if (calibration_scene) fs::remove(ref.capture / "calibration/scene/mine.txt");
  fs::create_directories(ref.capture / "my_empty_folder");  // holds no file: not in the way, and kept
  Result replaced = cider(args);
  ASSERT_EQ(replaced.code, 0) << replaced.out;
  EXPECT_EQ(load_manifest(ref.capture.string())["rig"]["render"]["spp"], 2);
  EXPECT_TRUE(fs::is_directory(ref.capture / "my_empty_folder"));
  // A user's file in any folder a capture may have, one at a time, some named like cider's,
  // under a --force that replaces the capture (another spp).
  const auto replaced_files = files_of(ref.capture);
  const std::string other = "render scenes/figurine.gltf --quiet --force --spp 3 --rig " + ref.rig.string() + " --out " +
                            ref.capture.string();
  for (const std::string user : {"mine.txt", "images/t00_c00_a00_l00.exr.bak", "images/t00_c00_a00_l00_mine.exr", "truth/notes.md",
                                 "scene/mine.bin", "ldr/mine.png", "hdr/t00_c00_a00_l00.tif", "calibration/mine.exr",
                                 "calibration/scene/mine.gltf", "calibration/hdr/mine.exr", "shards/render_0_of_2.json.txt"}) {
    fs::create_directories((ref.capture / user).parent_path());
    std::ofstream(ref.capture / user) << "a user's file";
    Result r = cider(other);
    EXPECT_EQ(r.code, 1) << user << "\n" << r.out;
    EXPECT_NE(r.out.find("(" + user + "); nothing was deleted"), std::string::npos) << user << "\n" << r.out;
    auto now = files_of(ref.capture);
    EXPECT_EQ(now.count(user), 1u) << user;
    now.erase(user);
    EXPECT_TRUE(now == replaced_files) << user << ": a file was deleted";
    fs::remove(ref.capture / user);
  }
}

// Two writers of one single-file output at once: each writes a temporary of its own and moves
// a whole file into place, so both succeed and whichever lands last, the file is whole: the
// bytes one writer alone writes, and no temporary is left behind.
// A capture with a calibration session and one camera at one turntable angle (the default
// rig's cameras and cube, one lamp), rendered into dir/capture; empty when the render failed.
fs::path calibration_capture(const fs::path& dir) {
  json rig = test::default_rig_json();
  rig["turntable"]["angles_deg"] = {0};
  rig["cameras"]["elevations_deg"] = {35};
  rig["lamps"]["arm_angles_deg"] = {45};
  rig["lamps"]["elevations_deg"] = {40};
  rig["held_out"] = json::array();
  rig["render"]["spp"] = 1;
  rig["calibration_target"]["turntable_angles_deg"] = {0};
  rig["calibration_target"]["scene"] = fs::absolute("scenes/calibration_cube.gltf").string();
  std::ofstream(dir / "rig.json") << rig.dump(2);
  const fs::path cap = dir / "capture";
  const Result rendered = cider("render scenes/figurine.gltf --quiet --rig " + (dir / "rig.json").string() + " --out " + cap.string());
  EXPECT_EQ(rendered.code, 0) << rendered.out;
  return rendered.code == 0 ? cap : fs::path();
}

// A calibration's numbers without its timings.
json calibration_figures(const fs::path& cap) {
  json j = json::parse(read_file((cap / "calibration" / "cameras_estimated.json").string()));
  for (const char* k : {"seconds", "software", "thread_seconds"}) j.erase(k);
  for (json& c : j["cameras"]) c.erase("seconds");
  return j;
}

// Runs `command` twice at once, each writing its output into logs[0] / logs[1]; says which
// exited 0.
struct Together {
  bool ok[2];
};
Together run_twice_at_once(const std::string& command, const fs::path logs[2]) {
  const std::string cmd = "(" + command + " >" + logs[0].string() + " 2>&1; echo first=$?) & (" + command + " >" +
                          logs[1].string() + " 2>&1; echo second=$?) & wait";
  std::string out;
  if (FILE* p = ::popen(cmd.c_str(), "r")) {
    char buf[256];
    for (size_t n; (n = std::fread(buf, 1, sizeof buf, p)) > 0;) out.append(buf, n);
    ::pclose(p);
  }
  return {{out.find("first=0") != std::string::npos, out.find("second=0") != std::string::npos}};
}

// Two writers of every single-file output at once (samples synth --out, resample --out,
// calibrate's cameras_estimated.json): each either writes a whole file or is refused naming the
// file (the file's or the capture's lock); the file is byte-identical to one writer's alone; no
// temporary and no file lock is left.
TEST(Reliability, TwoWritersOfOneFileLeaveAWholeFile) {
  const fs::path dir = test::temp_dir("two_writers");
  const fs::path cap = calibration_capture(dir);
  ASSERT_FALSE(cap.empty());
  struct Output {
    std::string command;  // writes `file`
    fs::path file;
  };
  const std::vector<Output> outputs = {
      {"samples synth --grid 48 --out " + (dir / "synth.smp").string(), dir / "synth.smp"},
      {"resample " + cap.string() + " --atlas 16 --quiet --force --out " + (dir / "r.bin").string(), dir / "r.bin"},
      {"calibrate " + cap.string(), cap / "calibration" / "cameras_estimated.json"},
  };
  for (const Output& o : outputs) {
    const Result single = cider(o.command);
    ASSERT_EQ(single.code, 0) << single.out;
    auto comparable = [&](const std::string& bytes) {  // a calibration's timings differ run to run
      return o.file.extension() != ".json" ? bytes : calibration_figures(cap).dump();
    };
    const std::string alone = comparable(read_file(o.file.string()));
    const std::string writer = std::string(CIDER_EXE) + " --threads 1 " + o.command;
    int refused = 0;
    const fs::path logs[2] = {dir / "first.log", dir / "second.log"};
    for (int round = 0; round < 3; ++round) {
      const Together t = run_twice_at_once(writer, logs);
      for (int w = 0; w < 2; ++w)
        if (!t.ok[w]) {
          ++refused;
          const std::string log = read_file(logs[w].string());
          EXPECT_TRUE(log.find("is being written by another cider process") != std::string::npos ||
                      log.find("is in use by another cider process") != std::string::npos)
              << o.command << "\n" << log;
        }
      EXPECT_TRUE(t.ok[0] || t.ok[1]) << o.command << ": one writer at least finishes";
      EXPECT_TRUE(comparable(read_file(o.file.string())) == alone) << o.command << ", round " << round;
      for (const auto& e : fs::recursive_directory_iterator(dir)) {
        const std::string name = e.path().filename().string();
        EXPECT_EQ(name.find(".partial"), std::string::npos) << e.path() << " (a temporary left behind)";
        EXPECT_FALSE(name.ends_with(".cider-lock") && name != FolderLock::kFileName) << e.path() << " (a file lock left behind)";
      }
    }
    std::printf("%s: %d of 6 writers refused by the lock\n", o.command.c_str(), refused);
  }
  // Without --force a samples file is written once: of two resamples started together on a
  // missing file, exactly one writes it (the lock covers the check that it is missing).
  const fs::path once = dir / "once.bin";
  const std::string writer = std::string(CIDER_EXE) + " --threads 1 resample " + cap.string() + " --atlas 16 --quiet --out " + once.string();
  for (int round = 0; round < 3; ++round) {
    fs::remove(once);
    const fs::path logs[2] = {dir / "first.log", dir / "second.log"};
    const Together t = run_twice_at_once(writer, logs);
    const int wrote = int(t.ok[0]) + int(t.ok[1]);
    EXPECT_EQ(wrote, 1) << "round " << round;
  }
}

// kill -9 at seeded random moments of a render, then --resume: identical to an uninterrupted run.
TEST(Reliability, RenderKilledAtRandomPointsResumesIdentically) {
  const auto t0 = std::chrono::steady_clock::now();
  Reference ref = rendered("killed_render");
  const double full_s = seconds_since(t0);
  const auto expect = images_of(ref.capture);
  std::mt19937_64 g(11);
  std::uniform_real_distribution<double> delay(0.1 * full_s, 0.9 * full_s);  // inside the run
  int kills = 0;
  for (int k = 0; k < 3; ++k) {
    const fs::path cap = ref.dir / ("killed" + std::to_string(k));
    const std::string args = "render scenes/figurine.gltf --quiet --rig " + ref.rig.string() + " --out " + cap.string();
    Result killed = cider(args, "timeout -s KILL " + std::to_string(delay(g)));
    kills += killed.code == 128 + 9;
    Result resumed = cider(args + " --resume");
    ASSERT_EQ(resumed.code, 0) << "killed run: " << killed.out << "\nresumed: " << resumed.out;
    EXPECT_TRUE(images_of(cap) == expect) << "kill " << k;
  }
  EXPECT_GE(kills, 2) << "the kills must land inside the run";
}

struct FitReference {
  fs::path dir, samples, fit;
};

FitReference fitted(const std::string& name) {
  FitReference r;
  r.dir = test::temp_dir(name);
  r.samples = r.dir / "samples.bin";
  r.fit = r.dir / "fit";
  Result s = cider("samples synth --grid 8 --lobes 1 --noise 0.01 --out " + r.samples.string());
  EXPECT_EQ(s.code, 0) << s.out;
  Result f = cider("fit " + r.samples.string() + " --method lm --lobes 1 --tile 16 --quiet --out " + r.fit.string());
  EXPECT_EQ(f.code, 0) << f.out;
  return r;
}

// A folder another process writes is refused, naming it: a run or a merge (exclusive) keeps
// every other writer out, shards (shared) run together but keep a run or a merge out; the
// lock goes when its holder ends (a killed holder too: the Killed... tests resume through it).
TEST(Reliability, FolderLockKeepsConcurrentWritersOut) {
  FitReference ref = fitted("folder_lock");
  const std::string fit = "fit " + ref.samples.string() + " --method lm --lobes 1 --tile 16 --quiet --out ";
  const fs::path out = ref.dir / "fit2";
  auto refused = [&](const Result& r) {
    return r.code == 1 && r.out.find(out.string()) != std::string::npos &&
           r.out.find("is in use by another cider process") != std::string::npos;
  };
  {
    const FolderLock run(out, false, "test");
    const Result whole = cider(fit + out.string());
    EXPECT_TRUE(refused(whole)) << whole.out;
    const Result shard = cider(fit + out.string() + " --shard 0/2");
    EXPECT_TRUE(refused(shard)) << shard.out;
    EXPECT_THROW(FolderLock(out, true, "test"), Error);
  }
  {
    const FolderLock sibling(out, true, "test");  // another shard of the same fit
    const Result shard = cider(fit + out.string() + " --shard 0/2");
    EXPECT_EQ(shard.code, 0) << shard.out;
    const Result merge = cider(fit + out.string() + " --resume");
    EXPECT_TRUE(refused(merge)) << merge.out;
  }
  const Result merge = cider(fit + out.string() + " --resume");
  EXPECT_EQ(merge.code, 0) << merge.out;
  EXPECT_EQ(test::without_seconds(read_file((out / "texels.csv").string())),
            test::without_seconds(read_file((ref.fit / "texels.csv").string())));
  EXPECT_TRUE(fs::exists(out / FolderLock::kFileName));
}

// Files of a newer format are refused with both versions named (the file's, with the cider
// that wrote it, and this cider's); every output records the cider that wrote it.
TEST(Reliability, NewerFormatsAreRefusedNamingBothVersions) {
  FitReference ref = fitted("newer_formats");
  const std::string here = std::string("this cider (") + tool_version() + ")";
  auto message = [](const std::function<void()>& read) {
    try {
      read();
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  // A fit written by a future cider.
  const fs::path fit_json = ref.fit / "fit.json";
  json f = json::parse(read_file(fit_json.string()));
  EXPECT_EQ(f["software"]["version"], tool_version());
  f["format_version"] = 99;
  f["software"]["version"] = "9.9.9";
  std::ofstream(fit_json) << f.dump(2);
  std::string m = message([&] { fit::read_surface_fit(ref.fit.string()); });
  EXPECT_NE(m.find(fit_json.string()), std::string::npos) << m;
  EXPECT_NE(m.find("cider-fit format_version 99, written by cider 9.9.9, is newer than " + here), std::string::npos) << m;
  EXPECT_NE(m.find("read it with cider 9.9.9 or later"), std::string::npos) << m;
  // A samples file of a future version (the version field right after the magic).
  EXPECT_EQ(fit::read_samples(ref.samples.string()).header["software"]["version"], tool_version());
  std::string bytes = read_file(ref.samples.string());
  const uint32_t v = 99;
  std::memcpy(bytes.data() + 8, &v, 4);
  std::ofstream(ref.samples, std::ios::binary) << bytes;
  m = message([&] { fit::read_samples(ref.samples.string()); });
  EXPECT_NE(m.find("samples file format_version 99, written by cider " + std::string(tool_version()) + ", is newer than " + here),
            std::string::npos) << m;
  // A capture manifest of a future version.
  const fs::path cap = ref.dir / "capture";
  fs::create_directories(cap);
  std::ofstream(cap / "manifest.json") << json{{"format", "cider-capture"}, {"format_version", 7},
                                                  {"software", {{"name", "cider"}, {"version", "2.0"}}}}.dump();
  m = message([&] { load_manifest(cap.string()); });
  EXPECT_NE(m.find("cider-capture format_version 7, written by cider 2.0, is newer than " + here), std::string::npos) << m;
}

// The one progress helper: into a log, plain lines at 1%, at every tenth and at the end, each
// with the count, percent, rate and time left; on a terminal one live line; off, nothing.
TEST(Reliability, ProgressPrintsPlainLinesInALogAndOneLiveLine) {
  auto run = [](bool enabled, bool live, size_t before) {
    std::FILE* f = std::tmpfile();
    {
      Progress p("fit", "tile", 200, enabled, before, f, live);
      for (int k = 1; k <= 200; ++k) p.update(k);
    }
    std::rewind(f);
    std::string text;
    for (int ch; (ch = std::fgetc(f)) != EOF;) text += char(ch);
    std::fclose(f);
    return text;
  };
  const std::string plain = run(true, false, 0);
  std::vector<std::string> lines;
  for (size_t a = 0, b; (b = plain.find('\n', a)) != std::string::npos; a = b + 1) lines.push_back(plain.substr(a, b - a));
  ASSERT_EQ(lines.size(), 11u) << plain;  // 1%, 10%, ..., 90%, and the end
  EXPECT_EQ(lines[0].rfind("[fit] tile 2/200    1%  ", 0), 0u) << lines[0];
  EXPECT_EQ(lines[1].rfind("[fit] tile 20/200   10%  ", 0), 0u) << lines[1];
  EXPECT_EQ(lines[9].rfind("[fit] tile 180/200   90%  ", 0), 0u) << lines[9];
  EXPECT_EQ(lines[10].rfind("[fit] tile 200/200  100%  ", 0), 0u) << lines[10];
  for (const std::string& l : lines) {
    EXPECT_NE(l.find(" tiles/s  "), std::string::npos) << l;
    EXPECT_NE(l.find(" s elapsed, ~"), std::string::npos) << l;
    EXPECT_EQ(l.find('\r'), std::string::npos) << l;
  }
  // Tiles done by an earlier run count in the line (not in the rate).
  EXPECT_NE(run(true, false, 50).find("[fit] tile 250/250  100%"), std::string::npos);
  const std::string live = run(true, true, 0);
  EXPECT_EQ(std::count(live.begin(), live.end(), '\r'), 200);
  EXPECT_EQ(std::count(live.begin(), live.end(), '\n'), 1);
  EXPECT_EQ(live.back(), '\n');
  EXPECT_EQ(run(false, false, 0), "");
}

// A tile damaged from outside (truncated; one digit changed) is found by its seal and fitted
// again; the merged texels.csv equals the original.
TEST(Reliability, FitResumeRefitsDamagedTiles) {
  FitReference ref = fitted("damaged_fit");
  const std::string expect = test::without_seconds(read_file((ref.fit / "texels.csv").string()));
  const fs::path t1 = ref.fit / "tiles/tile_000001.csv", t2 = ref.fit / "tiles/tile_000002.csv";
  fs::resize_file(t1, fs::file_size(t1) * 2 / 3);
  std::string b = read_file(t2.string());
  const size_t at = b.find(",0.") + 3;
  b[at] = b[at] == '5' ? '6' : '5';
  std::ofstream(t2, std::ios::binary) << b;
  Result r = cider("fit " + ref.samples.string() + " --method lm --lobes 1 --tile 16 --quiet --resume --out " + ref.fit.string());
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("tile 1 is fitted again: tile_000001.csv: it has no seal"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("tile 2 is fitted again: tile_000002.csv: its seal does not match"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("2 tiles were already done"), std::string::npos) << r.out;
  EXPECT_TRUE(test::without_seconds(read_file((ref.fit / "texels.csv").string())) == expect) << "texels.csv differs";
}

// Disk full while fitting: the fit fails naming the file; every tile under its final name is
// sealed and complete; moved to a disk with room, --resume gives the same texels.csv.
TEST(Reliability, FitOnAFullDiskLeavesNoDamagedTileAndResumes) {
  FitReference ref = fitted("fulldisk_fit");
  const std::string expect = test::without_seconds(read_file((ref.fit / "texels.csv").string()));
  uintmax_t room = 0;  // fit.json and about half the tiles
  for (auto& [n, b] : files_of(ref.fit))
    if (n.starts_with("tiles/tile_")) room += (b.size() + 4095) / 4096 * 4096 / 2;
  const fs::path mnt = ref.dir / "small_disk", out = mnt / "fit";
  fs::create_directories(mnt);
  const std::string size = "size=" + std::to_string(room / 4096 * 4096 + 3 * 4096);
  if (::mount("tmpfs", mnt.c_str(), "tmpfs", 0, size.c_str()) != 0)
    GTEST_SKIP() << "mounting a small tmpfs needs root (CAP_SYS_ADMIN): " << std::strerror(errno);
  const std::string args = " --method lm --lobes 1 --tile 16 --quiet --out ";
  Result full = cider("fit " + ref.samples.string() + args + out.string());
  EXPECT_NE(full.code, 0) << full.out;
  EXPECT_NE(full.out.find("No space left on device (disk full)"), std::string::npos) << full.out;
  size_t tiles = 0;
  for (auto& [name, bytes] : files_of(out)) {
    EXPECT_EQ(name.find(".partial"), std::string::npos) << name << " (a temporary left behind)";
    tiles += name.starts_with("tiles/") && name.ends_with(".csv");
  }
  EXPECT_GT(tiles, 0u) << "some tiles finish before the disk is full";
  EXPECT_LT(tiles, 4u);
  // The disk has no room left for fit.json's "failed" (it stays "running"): a reader says the
  // fit stopped, since no process holds the folder.
  const json stopped = json::parse(read_file((out / "fit.json").string()));
  if (stopped.value("status", "") == "failed") {
    EXPECT_NE(stopped.value("error", "").find("disk full"), std::string::npos) << stopped.dump(2);
  } else {
    EXPECT_EQ(stopped.value("status", ""), "running");
    try {
      fit::read_surface_fit(out.string());
      ADD_FAILURE() << "an unfinished fit was read";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("the fit stopped before it finished"), std::string::npos) << e.what();
    }
  }
  const fs::path moved = ref.dir / "moved";
  fs::copy(out, moved, fs::copy_options::recursive);
  ASSERT_EQ(::umount(mnt.c_str()), 0);
  Result resumed = cider("fit " + ref.samples.string() + args + moved.string() + " --resume");
  ASSERT_EQ(resumed.code, 0) << resumed.out;
  EXPECT_EQ(resumed.out.find("fitted again"), std::string::npos) << "no tile was damaged: " << resumed.out;
  EXPECT_NE(resumed.out.find(std::to_string(tiles) + " tiles were already done"), std::string::npos) << resumed.out;
  EXPECT_TRUE(test::without_seconds(read_file((moved / "texels.csv").string())) == expect) << "texels.csv differs";
}

// A damaged texels.csv is refused by the stages that read it, naming the file.
TEST(Reliability, DamagedFitResultIsRefused) {
  FitReference ref = fitted("damaged_texels");
  flip_byte(ref.fit / "texels.csv", fs::file_size(ref.fit / "texels.csv") / 2);
  try {
    fit::read_surface_fit(ref.fit.string());
    ADD_FAILURE() << "a damaged texels.csv was read";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("texels.csv: content differs from what was written"), std::string::npos) << e.what();
  }
}

TEST(Reliability, FitForceDeletesOnlyItsOwnFiles) {
  FitReference ref = fitted("force_fit");
  std::ofstream(ref.fit / "tiles" / "readme.md") << "mine";
  const std::string args = "fit " + ref.samples.string() + " --method lm --lobes 2 --quiet --force --out " + ref.fit.string();
  Result refused = cider(args);
  EXPECT_EQ(refused.code, 1) << refused.out;
  EXPECT_NE(refused.out.find("(tiles/readme.md); nothing was deleted"), std::string::npos) << refused.out;
  EXPECT_TRUE(fs::exists(ref.fit / "tiles/tile_000003.csv"));
  fs::remove(ref.fit / "tiles" / "readme.md");
  for (const std::string user : {"notes.txt", "texels.csv.bak", "tiles/tile_000003.csv.orig", "tiles/shard_notes.json"}) {
    std::ofstream(ref.fit / user) << "a user's file";
    Result r = cider(args);
    EXPECT_EQ(r.code, 1) << user << "\n" << r.out;
    EXPECT_NE(r.out.find("(" + user + "); nothing was deleted"), std::string::npos) << user << "\n" << r.out;
    EXPECT_TRUE(fs::exists(ref.fit / "tiles/tile_000003.csv")) << user;
    fs::remove(ref.fit / user);
  }
  Result replaced = cider(args);
  ASSERT_EQ(replaced.code, 0) << replaced.out;
  EXPECT_FALSE(fs::exists(ref.fit / "tiles/tile_000003.csv")) << "the old tiling's tiles are gone";
}

// kill -9 at seeded random moments of a fit, then --resume: texels.csv identical.
TEST(Reliability, FitKilledAtRandomPointsResumesIdentically) {
  FitReference ref = fitted("killed_fit");
  const std::string args_tail = " --method cider --preset fast --tile 8 --quiet --out ";
  const fs::path full = ref.dir / "cider_full";
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_EQ(cider("fit " + ref.samples.string() + args_tail + full.string()).code, 0);
  const double full_s = seconds_since(t0);
  const std::string expect = test::without_seconds(read_file((full / "texels.csv").string()));
  std::mt19937_64 g(5);
  std::uniform_real_distribution<double> delay(0.1 * full_s, 0.9 * full_s);  // inside the run
  int kills = 0;
  for (int k = 0; k < 3; ++k) {
    const fs::path out = ref.dir / ("cider_killed" + std::to_string(k));
    const std::string args = "fit " + ref.samples.string() + args_tail + out.string();
    kills += cider(args, "timeout -s KILL " + std::to_string(delay(g))).code == 128 + 9;
    Result resumed = cider(args + " --resume");
    ASSERT_EQ(resumed.code, 0) << resumed.out;
    EXPECT_TRUE(test::without_seconds(read_file((out / "texels.csv").string())) == expect) << "texels.csv differs, kill " << k;
  }
  EXPECT_GE(kills, 2) << "the kills must land inside the run";
}

// A value given on the command line goes through the checks of the same field in a file, with
// the file's message under the option's name, before any work: nothing is written.
TEST(Reliability, CommandLineValuesAreCheckedLikeFileFields) {
  Reference ref = rendered("cli_values");
  FitReference fit = fitted("cli_values_fit");
  const fs::path out = ref.dir / "never_written";
  const std::string rig = " --rig " + ref.rig.string(), o = " --quiet --out " + out.string();
  const std::string cap = ref.capture.string(), samples = fit.samples.string();
  // A rig whose cameras look past the object: the render's preflight refuses it after the
  // output folder's lock was taken, and the refusal leaves no folder.
  json away = test::tiny_rig_json(64, 48);
  away.erase("calibration_target");
  away["cameras"]["intrinsics"]["cx"] = 5000;
  std::ofstream(ref.dir / "away.json") << away.dump(2);
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"render scenes/figurine.gltf --rig " + (ref.dir / "away.json").string() + o, "no camera of the rig sees any part of the object"},
      {"render scenes/figurine.gltf --spp 0" + rig + o, "--spp 0: field \"render.spp\" = 0 is outside [1, 65536]"},
      {"render scenes/figurine.gltf --max-depth 0" + rig + o, "field \"render.max_depth\" = 0 is outside [1, 1024]"},
      {"render scenes/figurine.gltf --lamp-radius -1" + rig + o, "field \"lamps.lamp_radius_m\" = -1 is outside [0, 1]"},
      {"render scenes/figurine.gltf --seed -3" + rig + o, "field \"render.seed\" = -3 is outside"},
      {"fit " + samples + " --min-samples 0" + o, "--min-samples 0: min_samples must be >= 1"},
      {"fit " + samples + " --tile -5" + o, "--tile -5: tile_texels must be >= 1"},
      {"fit " + samples + " --population 0" + o, "--population 0: jDE population must be at least 4"},
      {"fit " + samples + " --stall -1" + o, "--stall -1: jDE stall_generations must be >= 0"},
      {"fit " + samples + " --polish-every -2" + o, "polish_every must be >= 0"},
      {"samples synth --noise nan --out " + (out / "s.bin").string(), "noise = nan: must be in [0, 10]"},
      {"resample " + cap + " --atlas -1 --out " + (out / "s.bin").string(), "atlas_resolution (--atlas) = -1: must be in [1, 65536]"},
      {"resample " + cap + " --min-cos 2 --out " + (out / "s.bin").string(), "min_cos (--min-cos) = 2: must be in [0, 1)"},
      {"resample " + cap + " --normal-noise nan --out " + (out / "s.bin").string(), "normal_noise_deg (--normal-noise) = nan"},
      {"resample " + cap + " --out " + samples, samples + ": exists; pass --force to replace it"},
      {"run scenes/figurine.gltf --atlas -1" + rig + o, "atlas_resolution (--atlas) = -1"},
      {"run scenes/figurine.gltf --min-samples 0 --methods lm" + rig + o, "method lm: min_samples must be >= 1"},
      {"run scenes/figurine.gltf --spp 0" + rig + o, "--spp 0: field \"render.spp\" = 0 is outside"},
      {"run scenes/figurine.gltf --noise-gain -1" + rig + o, "noise gain = -1: must be a finite number >= 0"},
      {"run scenes/figurine.gltf --ldr 10" + rig + o, "--ldr: expected 8 or 12 bits, got 10"},
      {"run scenes/figurine.gltf --white-level 0" + rig + o, "white_level (--white-level) = 0"},
      {"samples synth --out \"\"", "--out: is empty"},
      {"fit " + samples + " --out \"\"", "--out: is empty"},
      {"run scenes/figurine.gltf --slurm-dry-run" + rig + o, "--slurm-dry-run: needs --slurm N"},
  };
  // Values the command line's own checks refuse (CLI11's validation error, exit 105).
  const std::vector<std::pair<std::string, std::string>> validated = {
      {"--threads 0 run scenes/figurine.gltf" + rig + o, "--threads: must be a whole number in [1, 4096], got 0"},
      {"--threads -2 fit " + samples + o, "--threads: must be a whole number in [1, 4096], got -2"},
      {"fit " + samples + o + " --threads 0", "--threads: must be a whole number in [1, 4096], got 0"},
      {"run scenes/figurine.gltf --seed -1" + rig + o, "--seed: must be a whole number >= 0, got -1"},
      {"fit " + samples + " --seed -1" + o, "--seed: must be a whole number >= 0, got -1"},
      {"samples synth --seed -1 --out " + (out / "s.bin").string(), "--seed: must be a whole number >= 0, got -1"},
      {"resample " + cap + " --seed -1 --out " + (out / "s.bin").string(), "--seed: must be a whole number >= 0, got -1"},
      {"run scenes/figurine.gltf --slurm 0 --slurm-dry-run" + rig + o, "--slurm: must be a whole number in [1, 100000], got 0"},
  };
  for (const auto& [args, message] : validated) {
    Result r = cider(args);
    EXPECT_EQ(r.code, 105) << args << "\n" << r.out;
    EXPECT_NE(r.out.find(message), std::string::npos) << args << "\n" << r.out;
    EXPECT_FALSE(fs::exists(out)) << args << " wrote " << out;
  }
  for (const auto& [args, message] : cases) {
    Result r = cider(args);
    EXPECT_EQ(r.code, 1) << args << "\n" << r.out;
    EXPECT_NE(r.out.find(message), std::string::npos) << args << "\n" << r.out;
    EXPECT_FALSE(fs::exists(out)) << args << " wrote " << out;
    fs::remove_all(out);
  }
}

// The LDR sensor's calibration keeps the HDR images an earlier run merged only when they match
// its records: a damaged one is merged again, named, and equals the original.
TEST(Reliability, SensorCalibrationRemergesADamagedHdrImage) {
  const fs::path dir = test::temp_dir("damaged_hdr");
  json rig = json::parse(read_file(tiny_rig(dir).string()));
  rig["ldr"]["enabled"] = true;
  std::ofstream(dir / "rig_ldr.json") << rig.dump(2);
  const fs::path cap = dir / "capture";
  ASSERT_EQ(cider("render scenes/figurine.gltf --quiet --rig " + (dir / "rig_ldr.json").string() + " --out " + cap.string()).code, 0);
  Result first = cider("calibrate " + cap.string());
  ASSERT_EQ(first.code, 0) << first.out;
  const std::string image = "hdr/t00_c01_a00_l01.exr";
  const std::string original = read_file((cap / image).string());
  flip_byte(cap / image, original.size() / 2);
  Result again = cider("calibrate " + cap.string());
  ASSERT_EQ(again.code, 0) << again.out;
  EXPECT_NE(again.out.find("calibrate: merging again 1 HDR image(s) that did not match their record (first: " + image +
                           ": content differs"),
            std::string::npos)
      << again.out;
  EXPECT_TRUE(read_file((cap / image).string()) == original);
  EXPECT_NE(again.out.find("1 HDR images merged"), std::string::npos) << again.out;
  // The calibration's own record damaged (not JSON): it merges every image again, the same.
  std::ofstream(cap / "calibration" / "sensor_calibration.json") << "{ not json";
  Result third = cider("calibrate " + cap.string());
  ASSERT_EQ(third.code, 0) << third.out;
  EXPECT_NE(third.out.find("that did not match their record"), std::string::npos) << third.out;
  EXPECT_TRUE(read_file((cap / image).string()) == original);
}

// A setup that works poorly runs, and says so where the user reads the result: a 60 cm
// plane in a rig framed for a 4 cm object runs past every frame; the render warns, the
// manifest records it, and report.md lists it (with the resampler's note on the texels no
// camera saw, and the fit's on texels with too few samples) before its tables.
TEST(Reliability, PoorSetupsAreNamedInTheManifestAndTheReport) {
  const fs::path dir = test::temp_dir("poor_setup");
  const fs::path rig = tiny_rig(dir);
  Mesh plane = test::plane_mesh(0.60, 0.05);
  plane.uvs = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
  test::write_gltf(dir / "big.gltf", {plane}, {{{"rho_d", {0.5, 0.5, 0.5}}, {"lobes", json::array()}}});
  const std::string run = "run " + (dir / "big.gltf").string() + " --rig " + rig.string() + " --out " +
                          (dir / "run").string() + " --methods lm --cameras true --atlas 16 --no-plots --quiet";
  // The tiny rig gives a texel at most 9 training samples: nothing reaches the default 20.
  Result r = cider(run);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("fit: warning: no texel has enough samples to be fitted (min_samples 20; the most any texel has: 9)"),
            std::string::npos) << r.out;
  EXPECT_NE(r.out.find("render: warning: in 4 of 4 views the object runs past the frame"), std::string::npos) << r.out;
  EXPECT_NE(read_file((dir / "run" / "report.md").string()).find("- fit lm: no texel has enough samples"), std::string::npos);
  r = cider(run + " --min-samples 5");
  ASSERT_EQ(r.code, 0) << r.out;
  const json m = load_manifest((dir / "run" / "capture").string());
  ASSERT_EQ(m["warnings"].size(), 1u);
  const std::string md = read_file((dir / "run" / "report.md").string());
  EXPECT_NE(md.find("## Warnings\n\n- render: in 4 of 4 views the object runs past the frame"), std::string::npos) << md;
  EXPECT_NE(md.find("- resample: "), std::string::npos) << md;
  EXPECT_NE(md.find("(more than half) got no sample"), std::string::npos) << md;
  EXPECT_NE(md.find("- fit lm: "), std::string::npos) << md;
  EXPECT_NE(md.find("texels have fewer than min_samples (5) samples and are not fitted"), std::string::npos) << md;
}

// `cider run` of the figurine on the tiny rig with LM, the command the pipeline tests repeat.
std::string tiny_run(const fs::path& rig, const fs::path& out) {
  return "run scenes/figurine.gltf --rig " + rig.string() + " --out " + out.string() +
         " --methods lm --cameras true --atlas 8 --min-samples 5 --no-plots --quiet";
}

// An evaluation's scores without its times.
json scores(const fs::path& eval_json) {
  json s = json::parse(read_file(eval_json.string()))["summary"];
  s.erase("fit_wall_s");
  s.erase("seconds_per_texel");
  return s;
}

// A finished stage's output damaged or edited afterwards (a digit of eval.json, the samples
// file truncated): the next `cider run` finds it against pipeline.json's record, says so and
// makes it again; the results equal the first run's.
TEST(Reliability, PipelineRedoesAStageWhoseOutputWasDamaged) {
  const fs::path dir = test::temp_dir("damaged_stage");
  const fs::path rig = tiny_rig(dir), out = dir / "run";
  const std::string run = tiny_run(rig, out);
  ASSERT_EQ(cider(run).code, 0);
  const json first = json::parse(read_file((out / "eval-lm" / "eval.json").string()))["summary"];
  std::string ev = read_file((out / "eval-lm" / "eval.json").string());
  const size_t at = ev.find("\"psnr_train_db\": ") + 17;
  ev[at] = ev[at] == '1' ? '2' : '1';  // the first digit of the train PSNR
  std::ofstream(out / "eval-lm" / "eval.json", std::ios::binary) << ev;
  fs::resize_file(out / "samples.bin", fs::file_size(out / "samples.bin") - 100);
  Result again = cider(run);
  ASSERT_EQ(again.code, 0) << again.out;
  EXPECT_NE(again.out.find("samples.bin: " + std::to_string(fs::file_size(out / "samples.bin") - 100)), std::string::npos)
      << again.out;
  EXPECT_NE(again.out.find("since the stage finished; it runs again"), std::string::npos) << again.out;
  EXPECT_EQ(json::parse(read_file((out / "eval-lm" / "eval.json").string()))["summary"], first);
  // Nothing damaged: nothing runs.
  Result third = cider(run);
  EXPECT_EQ(third.out.find("runs again"), std::string::npos) << third.out;
}

// A mesh without UVs (surface patches, every texel at uv 0): the report draws no atlas map
// (it would be one meaningless cell) and says why.
TEST(Reliability, NoAtlasMapsForAMeshWithoutUvs) {
  const fs::path dir = test::temp_dir("no_uv");
  const fs::path rig = tiny_rig(dir);
  test::write_gltf(dir / "plate.gltf", {test::plane_mesh(0.03, 0.05)}, {{{"rho_d", {0.5, 0.5, 0.5}}, {"lobes", json::array()}}});
  Result r = cider("run " + (dir / "plate.gltf").string() + " --rig " + rig.string() + " --out " + (dir / "run").string() +
                   " --methods lm --cameras true --min-samples 5 --quiet");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("no atlas maps: the texels have no UV layout"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(dir / "run" / "plots" / "atlas_lm.png"));
  EXPECT_TRUE(fs::exists(dir / "run" / "plots" / "psnr.png")) << "the other plots are drawn";
}

// kill -9 at seeded random moments of a sweep, then the same command again: sweep.csv equals
// an uninterrupted sweep's (its timing columns aside).
TEST(Reliability, SweepKilledAtRandomPointsResumesIdentically) {
  const fs::path dir = test::temp_dir("killed_sweep");
  const fs::path rig = tiny_rig(dir);
  json cfg = {{"scene", fs::absolute("scenes/figurine.gltf").string()},
              {"rig", rig.string()},
              {"base", {{"atlas", 8}, {"cameras", "true"}, {"preset", "fast"}, {"min_samples", 5}, {"max_generations", 5}}},
              {"grid", {{"noise_gain", {0, 4000}}, {"methods", {"lm", "cider:fast"}}}}};
  std::ofstream(dir / "sweep.json") << cfg.dump(2);
  // Columns of sweep.csv that are times: blanked before comparing.
  auto without_times = [](const std::string& csv) {
    std::istringstream in(csv);
    std::string header, out;
    std::getline(in, header);
    std::vector<bool> timing;
    for (std::istringstream h(header); std::getline(h, header, ',');)
      timing.push_back(header == "fit_wall_s" || header == "seconds_per_texel" || header == "render_s");
    for (std::string line; std::getline(in, line);) {
      std::istringstream f(line);
      size_t k = 0;
      for (std::string v; std::getline(f, v, ','); ++k) out += (k < timing.size() && timing[k] ? "t" : v) + ",";
      out += "\n";
    }
    return out;
  };
  auto sweep = [&](const fs::path& out, const std::string& prefix = "") {
    return cider("sweep " + (dir / "sweep.json").string() + " --no-plots --quiet --out " + out.string(), prefix);
  };
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_EQ(sweep(dir / "full").code, 0);
  const double full_s = seconds_since(t0);
  const std::string expect = without_times(read_file((dir / "full" / "sweep.csv").string()));
  std::mt19937_64 g(3);
  std::uniform_real_distribution<double> delay(0.1 * full_s, 0.9 * full_s);  // inside the run
  int kills = 0;
  for (int k = 0; k < 3; ++k) {
    const fs::path out = dir / ("killed" + std::to_string(k));
    kills += sweep(out, "timeout -s KILL " + std::to_string(delay(g))).code == 128 + 9;
    Result resumed = sweep(out);
    ASSERT_EQ(resumed.code, 0) << resumed.out;
    EXPECT_TRUE(without_times(read_file((out / "sweep.csv").string())) == expect) << "sweep.csv differs, kill " << k;
  }
  EXPECT_GE(kills, 2) << "the kills must land inside the run";
}


// A capture edited after rendering never reaches a fit or a score: every reader (resample, eval)
// checks each image against the manifest's record as it reads it, and the manifest against the
// rig it records; each edit is refused naming the file and the field, and the refused stage
// leaves the good earlier result under its output (a samples file, an evaluation) as it was.
TEST(Reliability, EditedCapturesAreRefusedByEveryReader) {
  Reference ref = rendered("edited_capture");
  const fs::path samples = ref.dir / "s.bin", fit = ref.dir / "fit", copy = ref.dir / "edited";
  Result res = cider("resample " + ref.capture.string() + " --atlas 8 --quiet --out " + samples.string());
  ASSERT_EQ(res.code, 0) << res.out;
  Result fitted = cider("fit " + samples.string() + " --method lm --lobes 1 --min-samples 3 --quiet --out " + fit.string());
  ASSERT_EQ(fitted.code, 0) << fitted.out;
  const json manifest = load_manifest(ref.capture.string());
  const std::string image0 = manifest["captures"][0]["image"], image1 = manifest["captures"][1]["image"];
  auto edit_manifest = [](const fs::path& cap, const std::function<void(json&)>& change) {
    json m = json::parse(read_file((cap / "manifest.json").string()));
    change(m);
    std::ofstream(cap / "manifest.json") << m.dump(2);
  };
  struct Edit {
    std::string what;
    std::function<void(const fs::path&)> apply;
    std::string message;
    bool resample_reads = true;  // the resampler reads no truth layer
  };
  const std::vector<Edit> edits = {
      {"a flipped bit in an image", [&](const fs::path& c) { flip_byte(c / image0, fs::file_size(c / image0) / 2); },
       image0 + ": content differs from what was written (damaged) (its record: "},
      {"two images swapped",
       [&](const fs::path& c) {
         fs::rename(c / image0, c / "swap.exr");
         fs::rename(c / image1, c / image0);
         fs::rename(c / "swap.exr", c / image1);
       },
       "the file was changed or damaged after it was written"},
      {"a damaged truth layer", [&](const fs::path& c) { flip_byte(c / "truth/view_000.exr", 2000); },
       "truth/view_000.exr: content differs from what was written (damaged) (its record: ", false},
      {"a lamp moved", [&](const fs::path& c) { edit_manifest(c, [](json& m) { m["captures"][3]["lamp_position_world_m"][0] = 0.5; }); },
       "captures[3].lamp_position_world_m[0] = 0.5 where its rig gives"},
      {"a capture deleted", [&](const fs::path& c) { edit_manifest(c, [](json& m) { m["captures"].erase(2); }); },
       "captures holds " + std::to_string(manifest["captures"].size() - 1) + " entries where its rig gives " +
           std::to_string(manifest["captures"].size())},
      {"an image path leaving the folder",
       [&](const fs::path& c) { edit_manifest(c, [](json& m) { m["captures"][1]["image"] = "../elsewhere.exr"; }); },
       "captures[1].image = \"../elsewhere.exr\" where its rig gives"},
      {"a negative lamp intensity",
       [&](const fs::path& c) { edit_manifest(c, [](json& m) { m["captures"][0]["lamp_intensity_W_per_sr"] = -1; }); },
       "captures[0].lamp_intensity_W_per_sr = -1 where its rig gives"},
      {"a camera moved",
       [&](const fs::path& c) { edit_manifest(c, [](json& m) { m["views"][0]["t_world_to_camera"][2] = 1.5; }); },
       "views[0].t_world_to_camera[2] = 1.5 where its rig gives"},
      {"a rig field out of range", [&](const fs::path& c) { edit_manifest(c, [](json& m) { m["rig"]["render"]["spp"] = 0; }); },
       "field \"render.spp\" = 0 is outside"},
      {"a file record outside the folder",
       [&](const fs::path& c) { edit_manifest(c, [](json& m) { m["files"]["../x.exr"] = m["files"][m["captures"][0]["image"].get<std::string>()]; }); },
       "files: \"../x.exr\" is not a path inside the capture folder"},
      {"an image's record removed",
       [&](const fs::path& c) { edit_manifest(c, [&](json& m) { m["files"].erase(image1); }); },
       "is complete but does not record " + image1},
  };
  // A good earlier result under each output: a failing stage must leave it as it was.
  const fs::path earlier_samples = ref.dir / "edited.bin", earlier_eval = ref.dir / "eval";
  fs::copy_file(samples, earlier_samples);
  Result good_eval = cider("eval " + ref.capture.string() + " " + fit.string() + " --samples " + samples.string() +
                           " --quiet --out " + earlier_eval.string());
  ASSERT_EQ(good_eval.code, 0) << good_eval.out;
  const auto eval_before = files_of(earlier_eval);
  for (const Edit& e : edits) {
    fs::remove_all(copy);
    fs::copy(ref.capture, copy, fs::copy_options::recursive);
    e.apply(copy);
    if (e.resample_reads) {
      Result r = cider("resample " + copy.string() + " --atlas 8 --quiet --force --out " + earlier_samples.string());
      EXPECT_EQ(r.code, 1) << e.what << "\n" << r.out;
      EXPECT_NE(r.out.find(e.message), std::string::npos) << e.what << "\n" << r.out;
      EXPECT_TRUE(read_file(earlier_samples.string()) == read_file(samples.string())) << e.what << ": the earlier samples file changed";
    }
    Result ev = cider("eval " + copy.string() + " " + fit.string() + " --samples " + samples.string() + " --quiet --out " +
                      earlier_eval.string());
    EXPECT_EQ(ev.code, 1) << e.what << "\n" << ev.out;
    EXPECT_NE(ev.out.find(e.message), std::string::npos) << e.what << "\n" << ev.out;
    EXPECT_TRUE(files_of(earlier_eval) == eval_before) << e.what << ": the earlier evaluation changed";
  }
  fs::remove_all(copy);
}

// `cider run` sees an image edited after its render: the view is rendered again (the capture is
// deterministic, so the results are the first run's), and a third run does nothing.
TEST(Reliability, RunRendersAgainAViewEditedAfterItsRender) {
  const fs::path dir = test::temp_dir("run_edited_image");
  const fs::path rig = tiny_rig(dir), out = dir / "run";
  const std::string run = tiny_run(rig, out);
  ASSERT_EQ(cider(run).code, 0);
  const json first = scores(out / "eval-lm" / "eval.json");
  const std::string image = load_manifest((out / "capture").string())["captures"][4]["image"];
  const std::string original = read_file((out / "capture" / image).string());
  flip_byte(out / "capture" / image, original.size() / 2);
  Result again = cider(run);
  ASSERT_EQ(again.code, 0) << again.out;
  EXPECT_NE(again.out.find(image + ": content differs from what was written"), std::string::npos) << again.out;
  EXPECT_TRUE(read_file((out / "capture" / image).string()) == original) << "the view is rendered as it was";
  EXPECT_EQ(scores(out / "eval-lm" / "eval.json"), first);
  Result third = cider(run);
  EXPECT_EQ(third.out.find("runs again"), std::string::npos) << third.out;
  EXPECT_NE(third.out.find("render                 up to date"), std::string::npos) << third.out;
  // A lamp moved in the manifest: the render runs again and writes the manifest from the rig.
  const std::string manifest = read_file((out / "capture" / "manifest.json").string());
  json m = json::parse(manifest);
  m["captures"][2]["lamp_position_world_m"][1] = 0.75;
  std::ofstream(out / "capture" / "manifest.json") << m.dump(2);
  Result fourth = cider(run);
  ASSERT_EQ(fourth.code, 0) << fourth.out;
  EXPECT_NE(fourth.out.find("manifest.json: " + std::to_string(m.dump(2).size()) + " bytes where"), std::string::npos) << fourth.out;
  EXPECT_EQ(load_manifest((out / "capture").string())["captures"][2]["lamp_position_world_m"],
            json::parse(manifest)["captures"][2]["lamp_position_world_m"]);
  EXPECT_EQ(scores(out / "eval-lm" / "eval.json"), first);
}

// The stages' keys name outputs relative to the run's folder and inputs by absolute path: the
// same run started from another working directory, or its folder moved, is up to date.
TEST(Reliability, RunIsRecognisedFromAnotherDirectoryAndAfterAMove) {
  const fs::path dir = test::temp_dir("run_cwd");
  const fs::path rig = tiny_rig(dir);
  fs::create_directories(dir / "a");
  const std::string scene = fs::absolute("scenes/figurine.gltf").string();
  const std::string opts = " --rig " + rig.string() + " --methods lm --cameras true --atlas 8 --min-samples 5 --no-plots --quiet";
  auto run_in = [&](const fs::path& cwd, const std::string& out) {
    return cider("run " + scene + " --out " + out + opts, "cd " + cwd.string() + " &&");
  };
  ASSERT_EQ(run_in(dir / "a", "run").code, 0);
  Result from_dir = run_in(dir, "a/run");
  EXPECT_EQ(from_dir.code, 0) << from_dir.out;
  EXPECT_EQ(from_dir.out.find(" s\n"), std::string::npos) << "a stage ran again:\n" << from_dir.out;
  Result absolute = run_in("/", (dir / "a" / "run").string());
  EXPECT_EQ(absolute.out.find(" s\n"), std::string::npos) << "a stage ran again:\n" << absolute.out;
  fs::rename(dir / "a" / "run", dir / "moved");
  Result moved = run_in(dir, "moved");
  EXPECT_EQ(moved.code, 0) << moved.out;
  EXPECT_EQ(moved.out.find(" s\n"), std::string::npos) << "a stage ran again after the move:\n" << moved.out;
}

// Samples files' texel records are checked as strictly as their samples: each defect is
// refused by the fit, naming the file and the texel.
TEST(Reliability, SamplesFileTexelRecordsAreChecked) {
  const fs::path dir = test::temp_dir("texel_records");
  const fs::path good = dir / "good.smp";
  ASSERT_EQ(cider("samples synth --grid 4 --lobes 1 --out " + good.string()).code, 0);
  const fit::SamplesFile base = fit::read_samples(good.string());
  ASSERT_GE(base.texels.size(), 3u);
  const uint64_t id1 = base.texels[1].id;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const std::vector<std::pair<std::function<void(fit::SamplesFile&)>, std::string>> defects = {
      {[&](fit::SamplesFile& f) { f.texels[1].normal[2] = nan; }, "texel " + std::to_string(id1) + ": normal is not a unit vector"},
      {[&](fit::SamplesFile& f) { for (float& v : f.texels[1].normal) v = 0; }, "texel " + std::to_string(id1) + ": normal is not a unit vector (length 0"},
      {[&](fit::SamplesFile& f) { f.texels[1].uv[0] = nan; }, "texel " + std::to_string(id1) + ": uv holds NaN or Inf"},
      {[&](fit::SamplesFile& f) { f.texels[1].position[1] = nan; }, "texel " + std::to_string(id1) + ": position holds NaN or Inf"},
      {[&](fit::SamplesFile& f) { f.texels[1].tangent[0] = 0, f.texels[1].tangent[2] = 1; },
       "texel " + std::to_string(id1) + ": tangent is not perpendicular to the normal"},
      {[&](fit::SamplesFile& f) { f.texels[2].id = f.texels[1].id; }, "texel " + std::to_string(id1) + " has two records"},
      {[&](fit::SamplesFile& f) { f.texels[2].first = f.texels[1].first; },
       "texels " + std::to_string(id1) + " and " + std::to_string(base.texels[2].id) + " share samples"},
      {[&](fit::SamplesFile& f) {
         for (uint64_t k = f.texels[1].first; k < f.texels[1].first + f.texels[1].count; ++k) f.samples[k].wi[2] = -f.samples[k].wi[2];
       },
       "texel " + std::to_string(id1) + " sample 0: wi.z = -"},
  };
  for (size_t i = 0; i < defects.size(); ++i) {
    fit::SamplesFile f = base;
    defects[i].first(f);
    const fs::path bad = dir / ("bad" + std::to_string(i) + ".smp");
    fit::write_samples(bad.string(), f);
    Result r = cider("fit " + bad.string() + " --method lm --lobes 1 --quiet --out " + (dir / "fit").string());
    EXPECT_EQ(r.code, 1) << i << ": " << r.out;
    EXPECT_NE(r.out.find(bad.string() + ": " + defects[i].second), std::string::npos) << i << ": " << r.out;
    EXPECT_FALSE(fs::exists(dir / "fit")) << i << ": a refused fit left its folder";
  }
}

// A black surface (every sample 0) fits to a black BRDF and is labelled ok, not poor_fit (the
// residual is 0 against samples whose RMS is 0).
TEST(Reliability, AllZeroSamplesFitAsBlackAndOk) {
  const fs::path dir = test::temp_dir("zero_samples");
  ASSERT_EQ(cider("samples synth --grid 4 --lobes 1 --out " + (dir / "s.smp").string()).code, 0);
  fit::SamplesFile f = fit::read_samples((dir / "s.smp").string());
  for (fit::SampleRecord& r : f.samples) r.rgb[0] = r.rgb[1] = r.rgb[2] = 0;
  fit::write_samples((dir / "zero.smp").string(), f);
  for (const std::string method : {"lm", "mslm"}) {
    const fs::path out = dir / ("fit-" + method);
    Result r = cider("fit " + (dir / "zero.smp").string() + " --method " + method + " --quiet --out " + out.string());
    ASSERT_EQ(r.code, 0) << r.out;
    const json info = json::parse(read_file((out / "fit.json").string()));
    EXPECT_EQ(info["this_run"]["poor_fit"], 0) << method << ": " << info["this_run"].dump();
    EXPECT_EQ(info["this_run"]["texels_fitted"], f.texels.size()) << method;
    const fit::SurfaceFit sf = fit::read_surface_fit(out.string());
    for (const fit::TexelFit& t : sf.texels)
      for (int c = 0; c < 3; ++c) EXPECT_LT(t.params.rho_d[c], 1e-6) << method << " texel " << t.id;
  }
}

// The same poses on every code path of OpenCV's own CPU dispatch: a calibration with OpenCV
// held to its SSE2 baseline (OPENCV_CPU_DISABLE) equals one on its default path (AVX-512 here),
// every number but the times.
TEST(Reliability, CalibrationIsTheSameOnEveryOpenCvPath) {
  const fs::path dir = test::temp_dir("opencv_paths");
  const fs::path cap = calibration_capture(dir);
  ASSERT_FALSE(cap.empty());
  ASSERT_EQ(cider("calibrate " + cap.string()).code, 0);
  const json best = calibration_figures(cap);
  Result low = cider("calibrate " + cap.string(), "OPENCV_CPU_DISABLE=AVX512-SKX,AVX512-COMMON,AVX512F,AVX2,FMA3,AVX,FP16,SSE4.2,SSE4.1,POPCNT,SSSE3,SSE3");
  ASSERT_EQ(low.code, 0) << low.out;
  EXPECT_EQ(low.out.find("unknown CPU feature"), std::string::npos) << low.out;  // OpenCV names a feature it does not know
  EXPECT_EQ(calibration_figures(cap), best);
}

}  // namespace
}  // namespace cider
