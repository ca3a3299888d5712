#include "cider/isa.h"

#include <atomic>
#include <cstdlib>

#include "cider/error.h"

namespace cider {
namespace {

constexpr int kUnset = -1;
std::atomic<int> chosen{kUnset};

void check_runnable(Isa isa, const std::string& source) {
  bool built = false;
  for (Isa i : built_isas()) built = built || i == isa;
  if (!built) throw Error(source, "this build has no kernels for it (" + std::string(built_isas().size() == 1 ? "a native build" : "a portable build") + ")");
  if (!cpu_supports(isa)) throw Error(source, "this CPU does not support it");
}

Isa best_or_env() {
  const char* env = std::getenv("CIDER_ISA");
  if (env && *env) {
    const std::string source = std::string("CIDER_ISA=") + env;
    const Isa isa = parse_isa(env, source);
    check_runnable(isa, source);
    return isa;
  }
  return runnable_isas().back();
}

}  // namespace

const char* to_string(Isa isa) {
  switch (isa) {
    case Isa::X86_64: return "x86-64";
    case Isa::X86_64_V3: return "x86-64-v3";
    case Isa::X86_64_V4: return "x86-64-v4";
    case Isa::Native: return "native";
  }
  return "?";
}

Isa parse_isa(const std::string& name, const std::string& source) {
  for (Isa i : {Isa::X86_64, Isa::X86_64_V3, Isa::X86_64_V4, Isa::Native})
    if (name == to_string(i)) return i;
  throw Error(source, "unknown instruction-set level \"" + name + "\" (x86-64, x86-64-v3, x86-64-v4 or native)");
}

bool cpu_supports(Isa isa) {
  switch (isa) {
    case Isa::X86_64: return true;
    case Isa::X86_64_V3:
      return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && __builtin_cpu_supports("bmi2");
    case Isa::X86_64_V4:
      return cpu_supports(Isa::X86_64_V3) && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
             __builtin_cpu_supports("avx512cd") && __builtin_cpu_supports("avx512dq") &&
             __builtin_cpu_supports("avx512vl");
    case Isa::Native: return true;  // the build machine's: a native build runs where it was built
  }
  return false;
}

const std::vector<Isa>& built_isas() {
#if defined(CIDER_KERNELS_NATIVE)
  static const std::vector<Isa> b{Isa::Native};
#else
  static const std::vector<Isa> b{Isa::X86_64, Isa::X86_64_V3, Isa::X86_64_V4};
#endif
  return b;
}

std::vector<Isa> runnable_isas() {
  std::vector<Isa> r;
  for (Isa i : built_isas())
    if (cpu_supports(i)) r.push_back(i);
  return r;
}

Isa kernel_isa() {
  int c = chosen.load(std::memory_order_relaxed);
  if (c == kUnset) {
    static const Isa initial = best_or_env();  // once per process, thread-safe
    c = chosen.load(std::memory_order_relaxed);
    if (c == kUnset) {
      chosen.store(int(initial), std::memory_order_relaxed);
      c = int(initial);
    }
  }
  return Isa(c);
}

void set_kernel_isa(Isa isa) {
  check_runnable(isa, "kernel level " + std::string(to_string(isa)));
  chosen.store(int(isa), std::memory_order_relaxed);
}

}  // namespace cider
