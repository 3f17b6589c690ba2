// grevit::tensor bf16 GEMM: the linear layers' products with AVX512-BF16 dot products.
//
// Each input is rounded to bfloat16 (8 bits of mantissa, round to nearest even, denormals to
// zero, as the CPU's own conversion does) and every product is accumulated in fp32, two input
// pairs per instruction (vdpbf16ps): twice the multiply-adds per instruction of an fp32 FMA, and
// half the bytes per operand. It is an option (set_linear_precision), not the default: the
// rounding moves a gradient by about 0.4% of its size, and whether learning minds is measured, not
// assumed (docs/speed.md).
//
// The operands are packed in pairs along the reduction: a packed matrix holds, for pair p and
// column j, one 32-bit word with the bf16 values of reduction indices 2p and 2p + 1 (an odd
// reduction length is padded with a zero). Both operands of one product use that layout, so a
// product's sum over the reduction runs in one fixed order whatever the rows around it: results
// do not depend on the blocking or on the thread count.
#pragma once

#include <cstdint>
#include <vector>

namespace grevit::tensor {

enum class LinearPrecision { fp32, bf16 };

// Whether this CPU (and this build: x86-64 with GCC or Clang) runs the bf16 dot products, and
// the AVX-512 kernels are in use (not lowered by GREVIT_CPU_ISA).
bool cpu_has_bf16_dot();

// The precision of tensor::linear and tensor::linear_backward's products in this process:
// fp32 unless set here or by the environment variable GREVIT_LINEAR_PRECISION=bf16|fp32 (read
// once, at the first call). bf16 on a CPU without AVX512-BF16, or an unknown name in the
// variable, throws std::runtime_error naming what was asked and what this CPU has.
LinearPrecision linear_precision();
void set_linear_precision(LinearPrecision precision);
const char* linear_precision_name(LinearPrecision precision);
// "fp32" or "bf16" to the enum; anything else throws std::invalid_argument naming the choices.
LinearPrecision parse_linear_precision(const char* name);

// The nearest bfloat16 of x (round to nearest even; a denormal to the zero of its sign; NaN stays NaN),
// as its 16 bits, and back.
uint16_t to_bf16(float x);
float from_bf16(uint16_t bits);

// A matrix packed in reduction pairs: words[p * stride + j] holds column j's entries 2p, 2p + 1
// (low half the even one). stride is cols rounded up to the kernel's column panel; the padding
// (and an odd reduction's last high half) is zero.
struct Bf16Pairs {
  std::vector<uint32_t> words;
  int64_t reduction = 0;  // entries along the reduction (pairs = (reduction + 1) / 2)
  int64_t pairs = 0;
  int64_t cols = 0;
  int64_t stride = 0;
};

// Packs the reduction x cols matrix whose entry (k, j) is src[k * k_stride + j * j_stride].
Bf16Pairs pack_bf16_pairs(const float* src, int64_t reduction, int64_t cols, int64_t k_stride, int64_t j_stride);

// C (M x b.cols, row stride ldc) = (accumulate ? C : 0) + A B [+ residual] [+ bias], where A is
// M x K with rows contiguous along K (A(i, k) = a[i * lda + k]), b is B packed with reduction K,
// residual (optional) an M x b.cols matrix of row stride ld_residual and bias (optional) a row of
// b.cols: a linear layer's whole forward in one pass over C.
void gemm_bf16_rows(int64_t M, const float* a, int64_t lda, const Bf16Pairs& b, float* c, int64_t ldc,
                    bool accumulate, const float* bias = nullptr, const float* residual = nullptr,
                    int64_t ld_residual = 0);

// The same with A given by its transpose packed (at = pack_bf16_pairs of A^T: K x M), for
// products whose reduction runs down both operands' rows (a weight gradient dY^T X).
void gemm_bf16_packed(const Bf16Pairs& at, const Bf16Pairs& b, float* c, int64_t ldc, bool accumulate);

}  // namespace grevit::tensor
