#pragma once
// The samples file: per-texel reflectance samples, the contract between the resampler and
// the fitter (docs/samples-format.md). Little-endian binary:
//
//   "CIDERSMP" | u32 version (3) | u32 header bytes | u64 texels | u64 samples
//   | JSON header | texel records (68 bytes each) | sample records (44 bytes each) | u64 checksum
//
// texel record: u64 id, u64 first sample, u32 sample count, i32 surface id, f32 uv[2],
//               f32 position[3] (world, m), f32 normal[3], f32 tangent[3] (world, unit)
// sample record: f32 wi[3], f32 wo[3] (texel tangent frame, unit), f32 reflectance rgb[3]
//                (1/sr), u32 capture index, f32 sigma (the reflectance's standard
//                uncertainty, 1/sr; versions 1 and 2: 40 bytes, no sigma)
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cider/fit/texel.h"

namespace cider::fit {

// The version write_samples writes (read_samples also reads 1 and 2).
constexpr uint32_t kSamplesFormatVersion = 3;

struct TexelRecord {
  uint64_t id = 0;
  uint64_t first = 0;
  uint32_t count = 0;
  int32_t surface_id = -1;
  float uv[2] = {0, 0};
  float position[3] = {0, 0, 0};
  float normal[3] = {0, 0, 1};
  float tangent[3] = {1, 0, 0};
};

struct SampleRecord {
  float wi[3], wo[3], rgb[3];
  uint32_t capture = 0;
  float sigma = 0;  // standard uncertainty of rgb (1/sr); 0 for exact samples
};

struct SamplesFile {
  nlohmann::json header = nlohmann::json::object();
  std::vector<TexelRecord> texels;
  std::vector<SampleRecord> samples;
  uint64_t content_hash = 0;  // hash of the file's bytes (set by read_samples)
  uint32_t version = kSamplesFormatVersion;  // the file's (set by read_samples)
  bool has_sigma() const { return version >= 3; }  // versions 1 and 2 hold no sigma per sample

  // Texel i's samples as the fitter's SoA (with TexelData::sigma when has_sigma).
  TexelData texel(size_t i) const;
  // Appends a texel with its samples (fills first/count).
  void add(TexelRecord t, const std::vector<SampleRecord>& s);
};

// A texel's samples as records (capture index = sample index; sigma from TexelData::sigma, else 0).
std::vector<SampleRecord> to_records(const TexelData& t);

void write_samples(const std::string& path, const SamplesFile& f);
// Throws cider::Error naming the file (and the texel / sample) when the file is missing,
// truncated, of another format or version, inconsistent, or holds NaN/Inf.
// Only the JSON header (cheap on a large file); throws cider::Error naming the file.
nlohmann::json read_samples_header(const std::string& path);
SamplesFile read_samples(const std::string& path);

}  // namespace cider::fit
