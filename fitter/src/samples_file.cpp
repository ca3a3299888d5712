#include "cider/fit/samples_file.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "cider/error.h"
#include "cider/files.h"
#include "cider/format.h"
#include "cider/rng.h"

namespace cider::fit {
namespace {
constexpr char kMagic[8] = {'C', 'I', 'D', 'E', 'R', 'S', 'M', 'P'};
// 2: the file ends with a checksum (hash_bytes of every byte before it); 3: each sample
// carries its sigma. Versions 1 (no checksum) and 2 (no sigma) are still read.
constexpr uint32_t kVersion = kSamplesFormatVersion;
constexpr size_t kTexelBytes = 68;
size_t sample_bytes(uint32_t version) { return version >= 3 ? 44 : 40; }

template <class T>
void put(std::string& out, const T& v) {
  out.append(reinterpret_cast<const char*>(&v), sizeof(T));
}
template <class T>
T get(const char*& p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  p += sizeof(T);
  return v;
}

// A texel record as the fitter and the evaluation use it: a finite uv and position, a unit
// normal and a unit tangent perpendicular to it (its frame).
void check_texel_record(const TexelRecord& t, const std::string& path) {
  auto bad = [&](const std::string& why) { return Error(path, "texel " + std::to_string(t.id) + ": " + why); };
  for (float v : t.uv)
    if (!std::isfinite(v)) throw bad("uv holds NaN or Inf");
  for (float v : t.position)
    if (!std::isfinite(v)) throw bad("position holds NaN or Inf");
  double nn = 0, tt = 0, nt = 0;
  for (int c = 0; c < 3; ++c) {
    nn += double(t.normal[c]) * t.normal[c];
    tt += double(t.tangent[c]) * t.tangent[c];
    nt += double(t.normal[c]) * t.tangent[c];
  }
  if (!(std::abs(std::sqrt(nn) - 1) <= 1e-3)) throw bad("normal is not a unit vector (length " + std::to_string(std::sqrt(nn)) + ")");
  if (!(std::abs(std::sqrt(tt) - 1) <= 1e-3)) throw bad("tangent is not a unit vector (length " + std::to_string(std::sqrt(tt)) + ")");
  if (!(std::abs(nt) <= 1e-3)) throw bad("tangent is not perpendicular to the normal (cosine " + std::to_string(nt) + ")");
}

// Each texel once, and each sample in at most one texel's range.
void check_texel_layout(const std::vector<TexelRecord>& texels, const std::string& path) {
  std::vector<std::pair<uint64_t, size_t>> ids, ranges;
  for (size_t i = 0; i < texels.size(); ++i) {
    ids.push_back({texels[i].id, i});
    if (texels[i].count) ranges.push_back({texels[i].first, i});
  }
  std::sort(ids.begin(), ids.end());
  for (size_t k = 1; k < ids.size(); ++k)
    if (ids[k].first == ids[k - 1].first)
      throw Error(path, "texel " + std::to_string(ids[k].first) + " has two records (entries " + std::to_string(ids[k - 1].second) +
                            " and " + std::to_string(ids[k].second) + ")");
  std::sort(ranges.begin(), ranges.end());
  for (size_t k = 1; k < ranges.size(); ++k) {
    const TexelRecord& a = texels[ranges[k - 1].second];
    const TexelRecord& b = texels[ranges[k].second];
    if (b.first < a.first + a.count)
      throw Error(path, "texels " + std::to_string(a.id) + " and " + std::to_string(b.id) + " share samples (" +
                            std::to_string(b.first) + " lies in both ranges)");
  }
}
}  // namespace

TexelData SamplesFile::texel(size_t i) const {
  const TexelRecord& t = texels.at(i);
  TexelData d;
  d.id = t.id;
  if (header.contains("normal_jump_deg")) d.normal_jump_deg = header["normal_jump_deg"].at(i).get<double>();
  d.reserve(t.count);
  for (uint64_t k = t.first; k < t.first + t.count; ++k) {
    const SampleRecord& s = samples[k];
    double wi[3] = {s.wi[0], s.wi[1], s.wi[2]}, wo[3] = {s.wo[0], s.wo[1], s.wo[2]};
    // float storage: renormalise so the model sees unit vectors
    double li = std::sqrt(wi[0] * wi[0] + wi[1] * wi[1] + wi[2] * wi[2]);
    double lo = std::sqrt(wo[0] * wo[0] + wo[1] * wo[1] + wo[2] * wo[2]);
    for (int c = 0; c < 3; ++c) {
      wi[c] /= li;
      wo[c] /= lo;
    }
    double rgb[3] = {s.rgb[0], s.rgb[1], s.rgb[2]};
    d.add(wi, wo, rgb);
    if (has_sigma()) d.sigma.push_back(s.sigma);
  }
  return d;
}

std::vector<SampleRecord> to_records(const TexelData& t) {
  std::vector<SampleRecord> recs;
  recs.reserve(t.size());
  for (size_t j = 0; j < t.size(); ++j)
    recs.push_back({{float(t.wix[j]), float(t.wiy[j]), float(t.wiz[j])},
                    {float(t.wox[j]), float(t.woy[j]), float(t.woz[j])},
                    {float(t.r[j]), float(t.g[j]), float(t.b[j])},
                    uint32_t(j),
                    t.sigma.empty() ? 0.0f : float(t.sigma[j])});
  return recs;
}

void SamplesFile::add(TexelRecord t, const std::vector<SampleRecord>& s) {
  t.first = samples.size();
  t.count = uint32_t(s.size());
  texels.push_back(t);
  samples.insert(samples.end(), s.begin(), s.end());
}

void write_samples(const std::string& path, const SamplesFile& f) {
  nlohmann::json header = f.header;
  header["software"] = software_json();
  std::string head = header.dump();
  std::string out;
  out.reserve(32 + head.size() + f.texels.size() * kTexelBytes + f.samples.size() * sample_bytes(kVersion) + 8);
  out.append(kMagic, 8);
  put(out, kVersion);
  put(out, uint32_t(head.size()));
  put(out, uint64_t(f.texels.size()));
  put(out, uint64_t(f.samples.size()));
  out += head;
  for (const TexelRecord& t : f.texels) {
    put(out, t.id);
    put(out, t.first);
    put(out, t.count);
    put(out, t.surface_id);
    for (float v : t.uv) put(out, v);
    for (float v : t.position) put(out, v);
    for (float v : t.normal) put(out, v);
    for (float v : t.tangent) put(out, v);
  }
  for (const SampleRecord& s : f.samples) {
    for (float v : s.wi) put(out, v);
    for (float v : s.wo) put(out, v);
    for (float v : s.rgb) put(out, v);
    put(out, s.capture);
    put(out, s.sigma);
  }
  put(out, hash_bytes(out));
  write_file_atomic(path, out);
}

nlohmann::json read_samples_header(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path, "samples file not found or unreadable");
  char head[32];
  if (!in.read(head, 32) || std::memcmp(head, kMagic, 8) != 0) throw Error(path, "not a cider samples file (bad magic)");
  uint32_t bytes;
  std::memcpy(&bytes, head + 12, 4);
  std::string text(bytes, '\0');
  if (!in.read(text.data(), bytes)) throw Error(path, "truncated header");
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw Error(path, std::string("malformed JSON header: ") + e.what());
  }
}

SamplesFile read_samples(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path, "samples file not found or unreadable");
  std::string buf((std::istreambuf_iterator<char>(in)), {});
  if (buf.size() < 32 || std::memcmp(buf.data(), kMagic, 8) != 0) throw Error(path, "not a cider samples file (bad magic)");
  const char* p = buf.data() + 8;
  uint32_t version = get<uint32_t>(p), head_bytes = get<uint32_t>(p);
  uint64_t nt = get<uint64_t>(p), ns = get<uint64_t>(p);
  if (version < 1 || version > kVersion) {
    // The header (right after the fixed fields in every version) names the cider that wrote it.
    std::string writer;
    if (32 + uint64_t(head_bytes) <= buf.size()) {
      const auto h = nlohmann::json::parse(std::string(buf.data() + 32, head_bytes), nullptr, false);
      const auto& sw = h.is_object() && h.contains("software") ? h["software"] : nlohmann::json();
      if (sw.is_object() && sw.contains("version") && sw["version"].is_string()) writer = sw["version"].get<std::string>();
    }
    throw Error(path, format_version_problem("samples file", int(version), writer, 1, int(kVersion)));
  }
  const uint64_t checksum_bytes = version >= 2 ? 8 : 0;
  const uint64_t kSampleBytes = sample_bytes(version);
  // Overflow-safe size check before trusting the counts.
  if (nt > buf.size() / kTexelBytes || ns > buf.size() / kSampleBytes ||
      32 + uint64_t(head_bytes) + nt * kTexelBytes + ns * kSampleBytes + checksum_bytes != buf.size())
    throw Error(path, "file size " + std::to_string(buf.size()) + " does not match its " + std::to_string(nt) +
                          " texels and " + std::to_string(ns) + " samples (truncated?)");
  if (checksum_bytes) {
    uint64_t stored;
    std::memcpy(&stored, buf.data() + buf.size() - 8, 8);
    if (stored != hash_bytes(std::string_view(buf.data(), buf.size() - 8)))
      throw Error(path, "checksum does not match the contents: the file is damaged (write it again with cider resample)");
  }
  SamplesFile f;
  f.content_hash = hash_bytes(buf);
  f.version = version;
  try {
    f.header = nlohmann::json::parse(std::string(p, head_bytes));
  } catch (const nlohmann::json::exception& e) {
    throw Error(path, std::string("malformed JSON header: ") + e.what());
  }
  p += head_bytes;
  if (f.header.contains("normal_jump_deg")) {
    const nlohmann::json& jumps = f.header["normal_jump_deg"];
    if (!jumps.is_array() || jumps.size() != nt)
      throw Error(path, "header normal_jump_deg must be an array of one value per texel (" + std::to_string(nt) + ")");
    for (size_t i = 0; i < jumps.size(); ++i)
      if (!jumps[i].is_number() || !std::isfinite(jumps[i].get<double>()) || jumps[i].get<double>() < 0)
        throw Error(path, "header normal_jump_deg[" + std::to_string(i) + "] is not a finite angle >= 0");
  }
  f.texels.resize(nt);
  for (TexelRecord& t : f.texels) {
    t.id = get<uint64_t>(p);
    t.first = get<uint64_t>(p);
    t.count = get<uint32_t>(p);
    t.surface_id = get<int32_t>(p);
    for (float& v : t.uv) v = get<float>(p);
    for (float& v : t.position) v = get<float>(p);
    for (float& v : t.normal) v = get<float>(p);
    for (float& v : t.tangent) v = get<float>(p);
    if (t.first + t.count > ns || t.first + t.count < t.first)
      throw Error(path, "texel " + std::to_string(t.id) + " refers to samples beyond the end of the file");
    check_texel_record(t, path);
  }
  check_texel_layout(f.texels, path);
  f.samples.resize(ns);
  for (SampleRecord& s : f.samples) {
    for (float& v : s.wi) v = get<float>(p);
    for (float& v : s.wo) v = get<float>(p);
    for (float& v : s.rgb) v = get<float>(p);
    s.capture = get<uint32_t>(p);
    if (f.has_sigma()) s.sigma = get<float>(p);
  }
  for (const TexelRecord& t : f.texels)
    for (uint64_t k = t.first; k < t.first + t.count; ++k) {
      const SampleRecord& s = f.samples[k];
      const float* v = s.wi;
      for (int i = 0; i < 9; ++i)
        if (!std::isfinite(v[i]))
          throw Error(path, "texel " + std::to_string(t.id) + " sample " + std::to_string(k - t.first) + " holds NaN or Inf");
      if (!(std::isfinite(s.sigma) && s.sigma >= 0))
        throw Error(path, "texel " + std::to_string(t.id) + " sample " + std::to_string(k - t.first) + ": sigma " +
                              std::to_string(s.sigma) + " is not a finite value >= 0");
      double li = std::sqrt(double(s.wi[0]) * s.wi[0] + double(s.wi[1]) * s.wi[1] + double(s.wi[2]) * s.wi[2]);
      double lo = std::sqrt(double(s.wo[0]) * s.wo[0] + double(s.wo[1]) * s.wo[1] + double(s.wo[2]) * s.wo[2]);
      if (std::abs(li - 1) > 1e-3 || std::abs(lo - 1) > 1e-3)
        throw Error(path, "texel " + std::to_string(t.id) + " sample " + std::to_string(k - t.first) + ": direction is not a unit vector");
      // Directions are in the texel's frame: z < 0 is below its surface, where no light reaches
      // it or leaves it (the resampler keeps z >= min_cos >= 0).
      if (s.wi[2] < 0 || s.wo[2] < 0)
        throw Error(path, "texel " + std::to_string(t.id) + " sample " + std::to_string(k - t.first) + ": " +
                              (s.wi[2] < 0 ? "wi" : "wo") + ".z = " + std::to_string(s.wi[2] < 0 ? s.wi[2] : s.wo[2]) +
                              " lies below the texel's horizon");
    }
  return f;
}

}  // namespace cider::fit
