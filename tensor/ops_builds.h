// The functions of each build of tensor/ops.cpp (tensor/ops_list.h), declared in their
// namespaces isa_baseline and, on x86-64 (GREVIT_X86_ISA_VARIANTS), isa_avx2 and isa_avx512:
// for the dispatching definitions (tensor/ops_dispatch.cpp) and the tests that compare the builds.
#pragma once

#include <cstdint>
#include <vector>

#include "tensor/op_results.h"
#include "tensor/tensor.h"

namespace grevit::tensor {

#define GREVIT_TENSOR_OP(R, N, P, A) R N P;
namespace isa_baseline {
#include "tensor/ops_list.h"
}  // namespace isa_baseline
#if defined(GREVIT_X86_ISA_VARIANTS)
namespace isa_avx2 {
#include "tensor/ops_list.h"
}  // namespace isa_avx2
namespace isa_avx512 {
#include "tensor/ops_list.h"
}  // namespace isa_avx512
#endif
#undef GREVIT_TENSOR_OP

}  // namespace grevit::tensor
