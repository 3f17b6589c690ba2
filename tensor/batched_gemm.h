// A raw-pointer kernel the tensor layer's own ops share (tensor/indexing.cpp's broadcast_matmul),
// compiled with tensor/ops.cpp once per instruction set and dispatched like its ops.
#pragma once

#include <cstdint>

namespace grevit::tensor {

// out[i] = op(a + offset_a[i] * M*K) x op(b + offset_b[i] * K*N) for i < batches: row-major
// [M, K] (or [K, M] with trans_a) times [K, N] (or [N, K] with trans_b) into out + i * M*N. One
// product per batch, each on one thread inside an OpenMP loop (the same result on any thread count).
void batched_gemm(const float* a, const float* b, float* out, const int64_t* offset_a, const int64_t* offset_b,
                  int64_t batches, int64_t M, int64_t N, int64_t K, bool trans_a, bool trans_b);

}  // namespace grevit::tensor
