// Micro-benchmark behind the choice of EXR writer and compression for captures:
// OpenImageIO against OpenEXR directly, and the compressions, on a capture-like image
// (320 x 240 RGB float, object in the middle of a black background).
#include <benchmark/benchmark.h>

#include <cmath>
#include <filesystem>
#include <vector>

#include "cider/image_io.h"

namespace {

std::vector<float> capture_like(int w, int h) {
  std::vector<float> px(size_t(w) * h * 3, 0.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double dx = (x - w / 2.0) / (w * 0.2), dy = (y - h / 2.0) / (h * 0.35);
      if (dx * dx + dy * dy > 1) continue;
      for (int c = 0; c < 3; ++c) px[3 * (size_t(y) * w + x) + c] = float(0.1 + 0.05 * std::sin(x * 0.3 + c) * std::cos(y * 0.2));
    }
  return px;
}

const std::string kPath = (std::filesystem::temp_directory_path() / "cider_bench_exr.exr").string();
// The benchmark's one file, removed when the program ends.
struct RemoveAtExit {
  ~RemoveAtExit() { std::filesystem::remove(kPath); }
} remove_at_exit;

void BM_WriteOpenEXR(benchmark::State& state) {
  auto px = capture_like(320, 240);
  auto comp = static_cast<cider::ExrCompression>(state.range(0));
  for (auto _ : state) cider::write_exr(kPath, 320, 240, {"R", "G", "B"}, px, false, comp);
  state.SetLabel(cider::to_string(comp));
  state.counters["bytes"] = double(std::filesystem::file_size(kPath));
}
BENCHMARK(BM_WriteOpenEXR)
    ->Arg(int(cider::ExrCompression::None))
    ->Arg(int(cider::ExrCompression::Rle))
    ->Arg(int(cider::ExrCompression::Zip))
    ->Arg(int(cider::ExrCompression::Piz))
    ->Unit(benchmark::kMillisecond);

void BM_WriteOIIOZip(benchmark::State& state) {
  auto px = capture_like(320, 240);
  for (auto _ : state) cider::write_exr_oiio(kPath, 320, 240, {"R", "G", "B"}, px);
  state.SetLabel("zip (OpenImageIO)");
  state.counters["bytes"] = double(std::filesystem::file_size(kPath));
}
BENCHMARK(BM_WriteOIIOZip)->Unit(benchmark::kMillisecond);

// The checked write every cider file goes through (write, fsync, close, rename), alone, for
// the bytes of an RLE capture: what the guarantees of docs/reliability.md cost per file.
void BM_CheckedWrite(benchmark::State& state) {
  const std::string bytes(222630, 'x');
  for (auto _ : state) cider::write_file_atomic(kPath, bytes);
  state.SetLabel("write_file_atomic (fsync), 222.6 kB");
}
BENCHMARK(BM_CheckedWrite)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
