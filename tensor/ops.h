// grevit::tensor ops — the CPU kernels, on Eigen maps and OpenMP, each run with the widest
// instruction set the CPU has (tensor/cpu_isa.h).
//
// Every op returns a new contiguous tensor (views are only Tensor::reshape and Tensor::rows).
// Shapes are checked and a mismatch throws ShapeError naming the op and the shapes.
// Parallel loops use fixed chunking, so a result does not depend on the number of threads.
#pragma once

#include <vector>

#include "tensor/op_results.h"
#include "tensor/tensor.h"

namespace grevit::tensor {

// ---- Elementwise, with NumPy broadcasting for the binary ops.
Shape broadcast_shapes(const Shape& a, const Shape& b);
Tensor add(const Tensor& a, const Tensor& b);
Tensor sub(const Tensor& a, const Tensor& b);
Tensor mul(const Tensor& a, const Tensor& b);
Tensor div(const Tensor& a, const Tensor& b);
Tensor maximum(const Tensor& a, const Tensor& b);
Tensor minimum(const Tensor& a, const Tensor& b);
Tensor add_scalar(const Tensor& a, float s);
Tensor mul_scalar(const Tensor& a, float s);
Tensor neg(const Tensor& a);
Tensor exp(const Tensor& a);
Tensor log(const Tensor& a);
Tensor sqrt(const Tensor& a);
Tensor tanh(const Tensor& a);
Tensor sigmoid(const Tensor& a);
Tensor relu(const Tensor& a);
Tensor gelu(const Tensor& a);  // exact form x * Phi(x), as PyTorch's default
Tensor pow(const Tensor& a, float exponent);
Tensor abs(const Tensor& a);
Tensor clamp(const Tensor& a, float lo, float hi);
// d gelu(x) / dx * grad, and relu's: kept here so autograd stays free of math kernels.
Tensor gelu_backward(const Tensor& x, const Tensor& grad);
Tensor relu_backward(const Tensor& x, const Tensor& grad);

// Sum a broadcast result back to `shape` (the reverse of broadcasting; used by backward).
Tensor sum_to_shape(const Tensor& a, const Shape& shape);

// ---- Reductions along one dimension (negative counts from the end).
Tensor sum(const Tensor& a, int dim, bool keepdim = false);
Tensor mean(const Tensor& a, int dim, bool keepdim = false);
Tensor sum_all(const Tensor& a);   // shape []
Tensor mean_all(const Tensor& a);  // shape []
MaxResult max(const Tensor& a, int dim, bool keepdim = false);

// ---- Softmax along the last dimension, optionally masked.
// `mask` (may be undefined) holds 1 for allowed and 0 for masked entries; its shape is either
// a's shape or a's trailing dimensions (broadcast over the leading ones). Masked entries get
// probability exactly 0 (log-probability -inf). A row with every entry masked yields all zeros
// from softmax and all -inf from log_softmax: never NaN.
Tensor softmax(const Tensor& a, const Tensor& mask = Tensor());
Tensor log_softmax(const Tensor& a, const Tensor& mask = Tensor());
// Backward of softmax given its output y: dx = y * (dy - sum(dy * y)).
Tensor softmax_backward(const Tensor& y, const Tensor& dy);
// Backward of log_softmax given its output y: dx = dy - softmax * sum(dy) (masked entries 0).
Tensor log_softmax_backward(const Tensor& y, const Tensor& dy);

// ---- Matrix products.
// 2-D [M,K] x [K,N]; 3-D batched [B,M,K] x [B,K,N]; or 3-D x 2-D (the matrix shared by the batch).
// trans_a / trans_b use the transpose of the last two dimensions of a / b.
Tensor matmul(const Tensor& a, const Tensor& b, bool trans_a = false, bool trans_b = false);

// Fused y = x W^T + b over the last dimension of x ([..., in]); W is [out, in], b is [out]
// or undefined. Rows are processed in cache-sized blocks with the bias added while hot. With a
// residual r (the output's shape, or undefined) y = r + x W^T + b: the block starts from r + b
// and the GEMM accumulates onto it, so a transformer's residual add costs no pass of its own.
Tensor linear(const Tensor& x, const Tensor& weight, const Tensor& bias, const Tensor& residual = Tensor());
// Gradients of linear given dy; dx is skipped when need_dx is false, dbias when has_bias is false.
LinearGrads linear_backward(const Tensor& x, const Tensor& weight, const Tensor& dy, bool need_dx, bool has_bias);

// ---- LayerNorm over the last dimension.
LayerNormResult layer_norm(const Tensor& x, const Tensor& gamma, const Tensor& beta, float eps);
LayerNormGrads layer_norm_backward(const Tensor& x, const Tensor& gamma, const Tensor& mean, const Tensor& rstd,
                                   const Tensor& dy);

// ---- Indexing and layout.
// out[i...] = a[i... with index[i...] at `dim`]; index has a's shape except at `dim`.
Tensor gather(const Tensor& a, int dim, const std::vector<int64_t>& index, const Shape& index_shape);
// The adjoint of gather: a zero tensor of `shape` with src added at the gathered places.
Tensor scatter_add(const Shape& shape, int dim, const std::vector<int64_t>& index, const Tensor& src);
Tensor transpose(const Tensor& a, int dim0, int dim1);
// [begin, end) along dim; a negative begin or end counts from the end (Python's a[-3:-1]).
Tensor slice(const Tensor& a, int dim, int64_t begin, int64_t end);
Tensor concat(const std::vector<Tensor>& parts, int dim);
// Copies `src` into the [begin, begin + src.dim(dim)) range of `dst` along `dim` (in place).
void copy_into_slice(Tensor& dst, int dim, int64_t begin, const Tensor& src);

// ---- Operators: the elementwise ops above, with a float on either side where it makes sense.
inline Tensor operator+(const Tensor& a, const Tensor& b) { return add(a, b); }
inline Tensor operator-(const Tensor& a, const Tensor& b) { return sub(a, b); }
inline Tensor operator*(const Tensor& a, const Tensor& b) { return mul(a, b); }
inline Tensor operator/(const Tensor& a, const Tensor& b) { return div(a, b); }
inline Tensor operator-(const Tensor& a) { return neg(a); }
inline Tensor operator+(const Tensor& a, float s) { return add_scalar(a, s); }
inline Tensor operator+(float s, const Tensor& a) { return add_scalar(a, s); }
inline Tensor operator-(const Tensor& a, float s) { return add_scalar(a, -s); }
inline Tensor operator-(float s, const Tensor& a) { return add_scalar(neg(a), s); }
inline Tensor operator*(const Tensor& a, float s) { return mul_scalar(a, s); }
inline Tensor operator*(float s, const Tensor& a) { return mul_scalar(a, s); }
inline Tensor operator/(const Tensor& a, float s) { return div(a, Tensor::scalar(s)); }
inline Tensor operator/(float s, const Tensor& a) { return div(Tensor::scalar(s), a); }

// ---- Comparisons for tests.
bool allclose(const Tensor& a, const Tensor& b, float rtol = 1e-5f, float atol = 1e-6f);
float max_abs_diff(const Tensor& a, const Tensor& b);

}  // namespace grevit::tensor
