// Differentiable ops over chosen axes: permute, softmax / log_softmax over any axis, and the
// matrix product that broadcasts its batch dimensions.
#pragma once

#include <vector>

#include "autograd/variable.h"

namespace grevit::autograd {

// out.shape[i] = a.shape[dims[i]] (tensor::permute); the gradient is permuted back.
Variable permute(const Variable& a, const std::vector<int>& dims);

// Softmax and log-softmax along `dim` (functions.h's forms work on the last dimension, with an
// optional mask).
Variable softmax(const Variable& a, int dim);
Variable log_softmax(const Variable& a, int dim);

// op(a) op(b) with every leading dimension broadcast (tensor::broadcast_matmul): [2, 1, M, K] x
// [3, K, N] -> [2, 3, M, N]. Each operand's gradient is summed back over the dimensions it was
// broadcast along.
Variable broadcast_matmul(const Variable& a, const Variable& b, bool trans_a = false, bool trans_b = false);

}  // namespace grevit::autograd
