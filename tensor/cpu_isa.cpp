#include "tensor/cpu_isa.h"

#include <cstdlib>
#include <stdexcept>
#include <string>

namespace grevit::tensor {

namespace {

// GREVIT_X86_ISA_VARIANTS: the build compiled the AVX2 and AVX-512 kernels (x86-64 only).
CpuIsa detect_cpu_isa() {
#if defined(GREVIT_X86_ISA_VARIANTS) && (defined(__GNUC__) || defined(__clang__))
  __builtin_cpu_init();
  // libgcc's checks include the operating system's support (XCR0) for the AVX and AVX-512 state.
  // x86-64-v4 is F, BW, CD, DQ and VL; x86-64-v3 adds to AVX2 FMA, BMI1/2, F16C, LZCNT, MOVBE.
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
      __builtin_cpu_supports("avx512cd") && __builtin_cpu_supports("avx512dq") &&
      __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
      __builtin_cpu_supports("bmi2"))
    return CpuIsa::avx512;
  bool v3 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && __builtin_cpu_supports("bmi") &&
            __builtin_cpu_supports("bmi2");
#if !defined(__clang__)  // clang 14's builtin does not know these two names (every AVX2 CPU has them)
  v3 = v3 && __builtin_cpu_supports("f16c") && __builtin_cpu_supports("movbe");
#endif
  if (v3) return CpuIsa::avx2;
#endif
  return CpuIsa::baseline;
}

CpuIsa choose_cpu_isa() {
  const CpuIsa best = best_supported_cpu_isa();
  const char* requested = std::getenv("GREVIT_CPU_ISA");
  if (requested == nullptr || *requested == '\0') return best;
  const std::string name(requested);
  for (const CpuIsa isa : {CpuIsa::baseline, CpuIsa::avx2, CpuIsa::avx512}) {
    if (name != cpu_isa_name(isa)) continue;
    if (static_cast<int>(isa) > static_cast<int>(best))
      throw std::runtime_error("GREVIT_CPU_ISA=" + name + ": this CPU (or this build) cannot run it; the widest it has is " +
                               cpu_isa_name(best));
    return isa;
  }
  throw std::runtime_error("GREVIT_CPU_ISA=" + name + ": unknown instruction set (expected baseline, avx2 or avx512)");
}

}  // namespace

CpuIsa best_supported_cpu_isa() {
  static const CpuIsa best = detect_cpu_isa();
  return best;
}

CpuIsa active_cpu_isa() {
  static const CpuIsa active = choose_cpu_isa();
  return active;
}

const char* cpu_isa_name(CpuIsa isa) {
  switch (isa) {
    case CpuIsa::avx2: return "avx2";
    case CpuIsa::avx512: return "avx512";
    case CpuIsa::baseline: break;
  }
  return "baseline";
}

}  // namespace grevit::tensor
