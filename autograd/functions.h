// Differentiable ops on Variables. Each op computes its value with grevit::tensor kernels and
// records, beside it, the backward that maps the result's gradient to its inputs' gradients.
#pragma once

#include <vector>

#include "autograd/variable.h"

namespace grevit::autograd {

// Elementwise (binary ops broadcast as NumPy does; gradients are summed back to each shape).
Variable add(const Variable& a, const Variable& b);
Variable sub(const Variable& a, const Variable& b);
Variable mul(const Variable& a, const Variable& b);
Variable div(const Variable& a, const Variable& b);
Variable add_scalar(const Variable& a, float s);
Variable mul_scalar(const Variable& a, float s);
Variable neg(const Variable& a);
Variable exp(const Variable& a);
Variable log(const Variable& a);
Variable sqrt(const Variable& a);
Variable pow(const Variable& a, float exponent);
Variable tanh(const Variable& a);
Variable sigmoid(const Variable& a);
Variable relu(const Variable& a);
Variable gelu(const Variable& a);

inline Variable operator+(const Variable& a, const Variable& b) { return add(a, b); }
inline Variable operator-(const Variable& a, const Variable& b) { return sub(a, b); }
inline Variable operator*(const Variable& a, const Variable& b) { return mul(a, b); }
inline Variable operator/(const Variable& a, const Variable& b) { return div(a, b); }
inline Variable operator-(const Variable& a) { return neg(a); }
// With a float on either side: x * 0.5f, 0.5f * x, x + 1.0f, 1.0f - x, x / 2.0f, 1.0f / x.
inline Variable operator+(const Variable& a, float s) { return add_scalar(a, s); }
inline Variable operator+(float s, const Variable& a) { return add_scalar(a, s); }
inline Variable operator-(const Variable& a, float s) { return add_scalar(a, -s); }
inline Variable operator-(float s, const Variable& a) { return add_scalar(neg(a), s); }
inline Variable operator*(const Variable& a, float s) { return mul_scalar(a, s); }
inline Variable operator*(float s, const Variable& a) { return mul_scalar(a, s); }
inline Variable operator/(const Variable& a, float s) { return div(a, Variable(Tensor::scalar(s))); }
inline Variable operator/(float s, const Variable& a) { return div(Variable(Tensor::scalar(s)), a); }

// Reductions.
Variable sum(const Variable& a, int dim, bool keepdim = false);
Variable mean(const Variable& a, int dim, bool keepdim = false);
Variable sum_all(const Variable& a);
Variable mean_all(const Variable& a);

// Softmax family along the last dimension; mask (a constant) as in tensor::softmax.
Variable softmax(const Variable& a, const Tensor& mask = Tensor());
Variable log_softmax(const Variable& a, const Tensor& mask = Tensor());

// Products and layers.
Variable matmul(const Variable& a, const Variable& b, bool trans_a = false, bool trans_b = false);
Variable linear(const Variable& x, const Variable& weight, const Variable& bias);  // bias may be undefined
// residual + x W^T + b in one op (a pre-LN block's residual connection); the residual's gradient
// is the output's.
Variable linear_residual(const Variable& x, const Variable& weight, const Variable& bias, const Variable& residual);
Variable layer_norm(const Variable& x, const Variable& gamma, const Variable& beta, float eps = 1e-5f);

// Layout and indexing.
Variable reshape(const Variable& a, const Shape& shape);
Variable transpose(const Variable& a, int dim0, int dim1);
// [begin, end) along dim; negative ends count from the end, as tensor::slice.
Variable slice(const Variable& a, int dim, int64_t begin, int64_t end);
Variable concat(const std::vector<Variable>& parts, int dim);
Variable gather(const Variable& a, int dim, const std::vector<int64_t>& index, const Shape& index_shape);

}  // namespace grevit::autograd
