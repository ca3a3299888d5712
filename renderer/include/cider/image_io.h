#pragma once
// OpenEXR reading and writing through OpenImageIO. Writes are atomic (a temporary file
// renamed into place), so an interrupted run never leaves a half-written image behind.
#include <string>
#include <vector>

namespace cider {

struct ExrImage {
  int width = 0, height = 0;
  std::vector<std::string> channels;
  std::vector<float> pixels;  // interleaved, row-major, channels.size() per pixel

  int channel(const std::string& name) const;  // index or -1
};

// `half` stores 16-bit floats (smaller files, ~1e-3 relative precision), else 32-bit.
void write_exr(const std::string& path, int width, int height, const std::vector<std::string>& channels,
               const std::vector<float>& pixels, bool half = false);
// Throws cider::Error naming the file when it is missing, unreadable or truncated.
ExrImage read_exr(const std::string& path);

}  // namespace cider
