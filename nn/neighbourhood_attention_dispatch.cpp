// The fused attention's public functions (nn/neighbourhood_attention_kernel.h), each forwarding
// to the build of nn/neighbourhood_attention_kernel.cpp for the instruction set chosen at run
// time (tensor/cpu_isa.h).
#include "nn/neighbourhood_attention_kernel.h"
#include "tensor/cpu_isa.h"

namespace grevit::nn::kernels {

// GREVIT_ATTENTION_KERNEL(name, (parameters), (arguments)), every one returning void.
#define GREVIT_ATTENTION_KERNELS                                                                          \
  GREVIT_ATTENTION_KERNEL(neighbourhood_attention_forward,                                                 \
                          (const GridNeighbourhood& g, AttentionShape s, float scale, const float* q,      \
                           const float* k, const float* v, int64_t qkv_stride, float* out,                 \
                           int64_t out_stride, float* lse),                                                \
                          (g, s, scale, q, k, v, qkv_stride, out, out_stride, lse))                        \
  GREVIT_ATTENTION_KERNEL(neighbourhood_attention_backward,                                                \
                          (const GridNeighbourhood& g, AttentionShape s, float scale, const float* q,      \
                           const float* k, const float* v, int64_t qkv_stride, const float* out,           \
                           const float* dout, int64_t out_stride, const float* lse, float* dq, float* dk,  \
                           float* dv, int64_t dqkv_stride, BackwardSchedule schedule),                     \
                          (g, s, scale, q, k, v, qkv_stride, out, dout, out_stride, lse, dq, dk, dv,       \
                           dqkv_stride, schedule))                                                         \
  GREVIT_ATTENTION_KERNEL(dense_masked_attention_forward,                                                  \
                          (const GridNeighbourhood& g, AttentionShape s, float scale, const float* q,      \
                           const float* k, const float* v, int64_t qkv_stride, float* out,                 \
                           int64_t out_stride, float* lse),                                                \
                          (g, s, scale, q, k, v, qkv_stride, out, out_stride, lse))                        \
  GREVIT_ATTENTION_KERNEL(dense_masked_attention_backward,                                                 \
                          (const GridNeighbourhood& g, AttentionShape s, float scale, const float* q,      \
                           const float* k, const float* v, int64_t qkv_stride, const float* out,           \
                           const float* dout, int64_t out_stride, const float* lse, float* dq, float* dk,  \
                           float* dv, int64_t dqkv_stride),                                                \
                          (g, s, scale, q, k, v, qkv_stride, out, dout, out_stride, lse, dq, dk, dv,       \
                           dqkv_stride))

#define GREVIT_ATTENTION_KERNEL(N, P, A) void N P;
namespace isa_baseline {
GREVIT_ATTENTION_KERNELS
}  // namespace isa_baseline
#if defined(GREVIT_X86_ISA_VARIANTS)
namespace isa_avx2 {
GREVIT_ATTENTION_KERNELS
}  // namespace isa_avx2
namespace isa_avx512 {
GREVIT_ATTENTION_KERNELS
}  // namespace isa_avx512
#endif
#undef GREVIT_ATTENTION_KERNEL

#if defined(GREVIT_X86_ISA_VARIANTS)
#define GREVIT_ATTENTION_KERNEL(N, P, A)                \
  void N P {                                            \
    switch (tensor::active_cpu_isa()) {                 \
      case tensor::CpuIsa::avx512: return isa_avx512::N A; \
      case tensor::CpuIsa::avx2: return isa_avx2::N A;  \
      case tensor::CpuIsa::baseline: break;             \
    }                                                   \
    isa_baseline::N A;                                  \
  }
#else
#define GREVIT_ATTENTION_KERNEL(N, P, A) \
  void N P { isa_baseline::N A; }
#endif
GREVIT_ATTENTION_KERNELS
#undef GREVIT_ATTENTION_KERNEL
#undef GREVIT_ATTENTION_KERNELS

}  // namespace grevit::nn::kernels
