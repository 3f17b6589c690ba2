// The public ops of tensor/ops.h, each forwarding to the build of tensor/ops.cpp for the
// instruction set chosen at run time (tensor/cpu_isa.h). The calls are qualified, so overload
// resolution never sees two builds at once.
#include "tensor/batched_gemm.h"
#include "tensor/cpu_isa.h"
#include "tensor/ops.h"
#include "tensor/ops_builds.h"

namespace grevit::tensor {

#if defined(GREVIT_X86_ISA_VARIANTS)
#define GREVIT_TENSOR_OP(R, N, P, A)                   \
  R N P {                                              \
    switch (active_cpu_isa()) {                        \
      case CpuIsa::avx512: return isa_avx512::N A;     \
      case CpuIsa::avx2: return isa_avx2::N A;         \
      case CpuIsa::baseline: break;                    \
    }                                                  \
    return isa_baseline::N A;                          \
  }
#else
#define GREVIT_TENSOR_OP(R, N, P, A) \
  R N P { return isa_baseline::N A; }
#endif
#include "tensor/ops_list.h"
#undef GREVIT_TENSOR_OP

}  // namespace grevit::tensor
