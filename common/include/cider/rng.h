#pragma once
// Counter-based random numbers. Every random decision is a pure function of
// (seed, stream ids), so results do not depend on tiling, thread count or order.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <initializer_list>
#include <numbers>
#include <string_view>

namespace cider {

inline uint64_t splitmix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// Hashes a list of integers into one 64-bit key (order matters).
inline uint64_t hash_ids(std::initializer_list<uint64_t> ids) {
  uint64_t h = 0x243F6A8885A308D3ull;
  for (uint64_t id : ids) h = splitmix64(h ^ splitmix64(id));
  return h;
}

// hash_ids({ids..., id}) from h = hash_ids({ids...}): a prefix shared by many streams is hashed once.
inline uint64_t hash_ids_extend(uint64_t h, uint64_t id) { return splitmix64(h ^ splitmix64(id)); }

// Hashes bytes (file contents, settings text) into 64 bits: the identity of a capture or a
// fit, so that --resume refuses to mix different inputs.
inline uint64_t hash_bytes(std::string_view s, uint64_t h = 0) {
  for (size_t i = 0; i < s.size(); i += 8) {
    uint64_t w = 0;
    std::memcpy(&w, s.data() + i, std::min<size_t>(8, s.size() - i));
    h = splitmix64(h ^ w);
  }
  return splitmix64(h ^ s.size());
}

// The top 53 of 64 random bits as a uniform double in [0, 1).
inline double unit_double(uint64_t bits) { return static_cast<double>(bits >> 11) * 0x1.0p-53; }

// PCG32 (O'Neill 2014): small state, good statistics, cheap to seed per pixel.
// Satisfies UniformRandomBitGenerator so std distributions can use it.
class Rng {
 public:
  using result_type = uint32_t;
  explicit Rng(uint64_t key) : state_(0), inc_((splitmix64(key ^ 0xDA3E39CB94B95BDBull) << 1u) | 1u) {
    next();
    state_ += splitmix64(key);
    next();
  }
  static constexpr result_type min() { return 0; }
  static constexpr result_type max() { return 0xFFFFFFFFu; }
  result_type operator()() { return next(); }

  uint32_t next() {
    uint64_t old = state_;
    state_ = old * 6364136223846793005ull + inc_;
    uint32_t xorshifted = static_cast<uint32_t>(((old >> 18u) ^ old) >> 27u);
    uint32_t rot = static_cast<uint32_t>(old >> 59u);
    return (xorshifted >> rot) | (xorshifted << ((-rot) & 31));
  }
  // Uniform in [0, 1) with 53 random bits.
  double uniform() {
    uint64_t hi = next(), lo = next();
    return unit_double((hi << 32) | lo);
  }
  // Standard normal by Box-Muller from two uniforms (the first in (0, 1], so log is finite).
  double normal() {
    const double u1 = 1.0 - uniform(), u2 = uniform();
    return std::sqrt(-2 * std::log(u1)) * std::cos(2 * std::numbers::pi * u2);
  }

 private:
  uint64_t state_, inc_;
};

// SplitMix64 as a counter-based stream: the i-th number is splitmix64(key + i), so a batch of
// streams can be drawn from in vectorised code (the renderer's next-event estimates do).
struct SplitMixStream {
  uint64_t key = 0, count = 0;
  double uniform() { return unit_double(splitmix64(key + count++)); }  // 53 random bits
};

}  // namespace cider
