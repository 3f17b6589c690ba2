// The ops of tensor/ops.h (and the kernel of tensor/batched_gemm.h) that tensor/ops.cpp defines,
// as one X-macro list: ops.cpp is compiled
// once per instruction set (tensor/cpu_isa.h), and this list declares each build's functions and
// the dispatching definitions of the public ones (tensor/ops_dispatch.cpp). An entry is
//   GREVIT_TENSOR_OP(return type, name, (parameters), (arguments))
// with the parameters as ops.h declares them, less the default arguments. A signature that differs
// from ops.h leaves the public function undefined: the link fails, so the two cannot drift apart.
// No include guard: the file is included once per use, with GREVIT_TENSOR_OP defined differently.
GREVIT_TENSOR_OP(Shape, broadcast_shapes, (const Shape& a, const Shape& b), (a, b))
GREVIT_TENSOR_OP(Tensor, add, (const Tensor& a, const Tensor& b), (a, b))
GREVIT_TENSOR_OP(Tensor, sub, (const Tensor& a, const Tensor& b), (a, b))
GREVIT_TENSOR_OP(Tensor, mul, (const Tensor& a, const Tensor& b), (a, b))
GREVIT_TENSOR_OP(Tensor, div, (const Tensor& a, const Tensor& b), (a, b))
GREVIT_TENSOR_OP(Tensor, maximum, (const Tensor& a, const Tensor& b), (a, b))
GREVIT_TENSOR_OP(Tensor, minimum, (const Tensor& a, const Tensor& b), (a, b))
GREVIT_TENSOR_OP(Tensor, add_scalar, (const Tensor& a, float s), (a, s))
GREVIT_TENSOR_OP(Tensor, mul_scalar, (const Tensor& a, float s), (a, s))
GREVIT_TENSOR_OP(Tensor, neg, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, exp, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, log, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, sqrt, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, tanh, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, sigmoid, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, relu, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, gelu, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, pow, (const Tensor& a, float exponent), (a, exponent))
GREVIT_TENSOR_OP(Tensor, abs, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, clamp, (const Tensor& a, float lo, float hi), (a, lo, hi))
GREVIT_TENSOR_OP(Tensor, gelu_backward, (const Tensor& x, const Tensor& grad), (x, grad))
GREVIT_TENSOR_OP(Tensor, relu_backward, (const Tensor& x, const Tensor& grad), (x, grad))
GREVIT_TENSOR_OP(Tensor, sum_to_shape, (const Tensor& a, const Shape& shape), (a, shape))
GREVIT_TENSOR_OP(Tensor, sum, (const Tensor& a, int dim, bool keepdim), (a, dim, keepdim))
GREVIT_TENSOR_OP(Tensor, mean, (const Tensor& a, int dim, bool keepdim), (a, dim, keepdim))
GREVIT_TENSOR_OP(Tensor, sum_all, (const Tensor& a), (a))
GREVIT_TENSOR_OP(Tensor, mean_all, (const Tensor& a), (a))
GREVIT_TENSOR_OP(MaxResult, max, (const Tensor& a, int dim, bool keepdim), (a, dim, keepdim))
GREVIT_TENSOR_OP(Tensor, softmax, (const Tensor& a, const Tensor& mask), (a, mask))
GREVIT_TENSOR_OP(Tensor, log_softmax, (const Tensor& a, const Tensor& mask), (a, mask))
GREVIT_TENSOR_OP(Tensor, softmax_backward, (const Tensor& y, const Tensor& dy), (y, dy))
GREVIT_TENSOR_OP(Tensor, log_softmax_backward, (const Tensor& y, const Tensor& dy), (y, dy))
GREVIT_TENSOR_OP(Tensor, matmul, (const Tensor& a, const Tensor& b, bool trans_a, bool trans_b),
                 (a, b, trans_a, trans_b))
GREVIT_TENSOR_OP(Tensor, linear, (const Tensor& x, const Tensor& weight, const Tensor& bias, const Tensor& residual),
                 (x, weight, bias, residual))
GREVIT_TENSOR_OP(LinearGrads, linear_backward,
                 (const Tensor& x, const Tensor& weight, const Tensor& dy, bool need_dx, bool has_bias),
                 (x, weight, dy, need_dx, has_bias))
GREVIT_TENSOR_OP(LayerNormResult, layer_norm, (const Tensor& x, const Tensor& gamma, const Tensor& beta, float eps),
                 (x, gamma, beta, eps))
GREVIT_TENSOR_OP(LayerNormGrads, layer_norm_backward,
                 (const Tensor& x, const Tensor& gamma, const Tensor& mean, const Tensor& rstd, const Tensor& dy),
                 (x, gamma, mean, rstd, dy))
GREVIT_TENSOR_OP(Tensor, gather, (const Tensor& a, int dim, const std::vector<int64_t>& index, const Shape& index_shape),
                 (a, dim, index, index_shape))
GREVIT_TENSOR_OP(Tensor, scatter_add, (const Shape& shape, int dim, const std::vector<int64_t>& index, const Tensor& src),
                 (shape, dim, index, src))
GREVIT_TENSOR_OP(Tensor, transpose, (const Tensor& a, int dim0, int dim1), (a, dim0, dim1))
GREVIT_TENSOR_OP(Tensor, slice, (const Tensor& a, int dim, int64_t begin, int64_t end), (a, dim, begin, end))
GREVIT_TENSOR_OP(Tensor, concat, (const std::vector<Tensor>& parts, int dim), (parts, dim))
GREVIT_TENSOR_OP(void, copy_into_slice, (Tensor& dst, int dim, int64_t begin, const Tensor& src), (dst, dim, begin, src))
GREVIT_TENSOR_OP(bool, allclose, (const Tensor& a, const Tensor& b, float rtol, float atol), (a, b, rtol, atol))
GREVIT_TENSOR_OP(float, max_abs_diff, (const Tensor& a, const Tensor& b), (a, b))
// tensor/batched_gemm.h
GREVIT_TENSOR_OP(void, batched_gemm,
                 (const float* a, const float* b, float* out, const int64_t* offset_a, const int64_t* offset_b,
                  int64_t batches, int64_t M, int64_t N, int64_t K, bool trans_a, bool trans_b),
                 (a, b, out, offset_a, offset_b, batches, M, N, K, trans_a, trans_b))
