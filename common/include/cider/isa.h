#pragma once
// Runtime dispatch of the hot kernels (the fit's objective, the renderer's shading batches):
// a portable build (the default) compiles each kernel file once per x86-64 level and calls the
// best one the CPU has; a CIDER_NATIVE build compiles them once for the build machine
// (docs/install.md). $CIDER_ISA (or set_kernel_isa) picks a level, e.g. to compare them.
#include <string>
#include <vector>

namespace cider {

enum class Isa {
  X86_64,     // the x86-64 baseline (SSE2)
  X86_64_V3,  // AVX2, FMA, BMI2 (Haswell and later)
  X86_64_V4,  // AVX-512 F/BW/CD/DQ/VL (Skylake-SP and later)
  Native,     // -march=native (a CIDER_NATIVE build: the only level it has)
};

const char* to_string(Isa isa);  // "x86-64", "x86-64-v3", "x86-64-v4", "native"
// Throws cider::Error(source, ...) for a name that is not a level.
Isa parse_isa(const std::string& name, const std::string& source);
bool cpu_supports(Isa isa);
// The levels this build has kernels for, lowest first.
const std::vector<Isa>& built_isas();
// The levels both built and supported by this CPU, lowest first.
std::vector<Isa> runnable_isas();
// The level the kernels run at: set_kernel_isa's, else $CIDER_ISA's (an error if this build or
// CPU lacks it), else the highest runnable level.
Isa kernel_isa();
// Throws cider::Error unless `isa` is runnable here.
void set_kernel_isa(Isa isa);

}  // namespace cider

// In a kernel family's dispatch file: each level's kernels live in the namespace isa_<level>;
// CIDER_FOR_EACH_ISA_NAMESPACE(X) expands X(isa_<level>) per built level (to declare them), and
// CIDER_ISA_DISPATCH(f, args...) returns isa_<level>::f(args...) for kernel_isa()'s level.
#if defined(CIDER_KERNELS_NATIVE)
#define CIDER_FOR_EACH_ISA_NAMESPACE(X) X(isa_native)
#define CIDER_ISA_CASES_(f, ...) \
  case ::cider::Isa::Native: return isa_native::f(__VA_ARGS__);
#else
#define CIDER_FOR_EACH_ISA_NAMESPACE(X) X(isa_x86_64) X(isa_x86_64_v3) X(isa_x86_64_v4)
#define CIDER_ISA_CASES_(f, ...)                                        \
  case ::cider::Isa::X86_64: return isa_x86_64::f(__VA_ARGS__);       \
  case ::cider::Isa::X86_64_V3: return isa_x86_64_v3::f(__VA_ARGS__); \
  case ::cider::Isa::X86_64_V4: return isa_x86_64_v4::f(__VA_ARGS__);
#endif
#define CIDER_ISA_DISPATCH(f, ...)               \
  switch (::cider::kernel_isa()) {               \
    CIDER_ISA_CASES_(f, __VA_ARGS__)             \
    default: __builtin_unreachable();            \
  }
