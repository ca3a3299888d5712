#pragma once
// OpenEXR reading and writing through OpenImageIO, and the LDR brackets' PNG codes. Images
// are encoded in memory and written with cider::write_file_atomic (checked writes, renamed
// into place), so a full disk or a kill never leaves a damaged image under its final name;
// the writers return the finished file's record for the stage's manifest.
#include <cstdint>
#include <string>
#include <vector>

#include "cider/files.h"

namespace cider {

struct ExrImage {
  int width = 0, height = 0;
  std::vector<std::string> channels;
  std::vector<float> pixels;  // interleaved, row-major, channels.size() per pixel

  int channel(const std::string& name) const;  // index or -1
};

// EXR compression; RLE is the default for captures: lossless, ~2.6x faster to write than ZIP
// and ~7% larger on renders with a black background (bench_exr, docs/performance.md).
enum class ExrCompression { None, Rle, Zip, Piz };
ExrCompression parse_exr_compression(const std::string& name, const std::string& source);
const char* to_string(ExrCompression c);

// `half` stores 16-bit floats (smaller files, ~1e-3 relative precision), else 32-bit.
// Written with OpenEXR directly, one thread per image; the capture writer compresses the
// images of a view in parallel (bench_exr compares OpenImageIO's writer).
FileRecord write_exr(const std::string& path, int width, int height, const std::vector<std::string>& channels,
                     const std::vector<float>& pixels, bool half = false, ExrCompression compression = ExrCompression::Rle);
// The same through OpenImageIO, kept for the I/O benchmark.
void write_exr_oiio(const std::string& path, int width, int height, const std::vector<std::string>& channels,
                    const std::vector<float>& pixels);
// Throws cider::Error naming the file when it is missing, unreadable or truncated.
ExrImage read_exr(const std::string& path);
// The same for a file a stage recorded: refused, naming the file and `record_file` (where the
// record is kept), unless its size and hash are the recorded ones (docs/reliability.md).
ExrImage read_exr(const std::string& path, const FileRecord& recorded, const std::string& record_file);

// Integer codes (the LDR sensor's brackets): an 8-bit (bits <= 8) or 16-bit RGB PNG,
// written atomically. Throws cider::Error naming the file.
FileRecord write_png_codes(const std::string& path, int width, int height, const std::vector<uint16_t>& codes, int bits);
// Reads codes back (as written: 8-bit or 16-bit RGB). Throws naming the file.
std::vector<uint16_t> read_png_codes(const std::string& path, int& width, int& height);
// The same for a recorded file (as read_exr with a record).
std::vector<uint16_t> read_png_codes(const std::string& path, const FileRecord& recorded, const std::string& record_file,
                                     int& width, int& height);

}  // namespace cider
