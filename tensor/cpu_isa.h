// Which instruction set the library's compute kernels run with, chosen at run time.
//
// The library layers are compiled for the baseline x86-64 (the programs of this project may be
// compiled for the build machine, GREVIT_NATIVE), so an installed package runs on any x86-64
// CPU. Their hot kernels (tensor/ops.cpp and the fused attention, nn/neighbourhood_attention_
// kernel.cpp) are compiled once per instruction set: baseline, AVX2 + FMA (x86-64-v3) and AVX-512
// (x86-64-v4), and each call runs the widest build this CPU supports. Other processors have the
// baseline build only.
#pragma once

namespace grevit::tensor {

enum class CpuIsa { baseline, avx2, avx512 };

// The instruction set of every dispatched kernel in this process, chosen on first use: the
// widest one that was built and that the CPU and the operating system support, or the one named
// by the environment variable GREVIT_CPU_ISA ("baseline", "avx2", "avx512"), which can only
// lower it (the test suite runs once more with GREVIT_CPU_ISA=baseline). An unknown name, or one
// the CPU cannot run, throws std::runtime_error naming the variable, the value and the choices.
CpuIsa active_cpu_isa();

// The widest instruction set built into the library that this CPU supports.
CpuIsa best_supported_cpu_isa();

// "baseline", "avx2" or "avx512".
const char* cpu_isa_name(CpuIsa isa);

}  // namespace grevit::tensor
