// grevit::tensor indexing, selection and axis ops: the pieces a library user reaches for beside
// the kernels of ops.h (permute, index_select, comparisons and where, min, softmax over any axis,
// a matmul that broadcasts its batch dimensions).
//
// Conventions as in ops.h: every op returns a new contiguous tensor, checks its shapes and throws
// ShapeError naming the op; a dimension may be negative (counted from the end); results do not
// depend on the number of threads.
#pragma once

#include <vector>

#include "tensor/ops.h"

namespace grevit::tensor {

// ---- Layout.
// out.shape[i] = a.shape[dims[i]]; dims is a permutation of 0..ndim-1 (negative entries count
// from the end). permute(a, {1, 0}) of a matrix is its transpose.
Tensor permute(const Tensor& a, const std::vector<int>& dims);
// The inverse permutation: permute(permute(a, dims), inverse_permutation(dims)) == a.
std::vector<int> inverse_permutation(const std::vector<int>& dims);

// ---- Indexing along one dimension.
// The entries of `indices` (each in [0, a.dim(dim)), repeats allowed) picked along `dim`:
// out.shape = a.shape with dim replaced by indices.size().
Tensor index_select(const Tensor& a, int dim, const std::vector<int64_t>& indices);
// The adjoint of index_select: a zero tensor of `shape` with the slices of src added at
// `indices` along `dim` (repeated indices add up).
Tensor index_add(const Shape& shape, int dim, const std::vector<int64_t>& indices, const Tensor& src);

// ---- Comparisons and selection (NumPy broadcasting); results hold 1 where true, 0 where false.
Tensor greater(const Tensor& a, const Tensor& b);
Tensor less(const Tensor& a, const Tensor& b);
Tensor equal(const Tensor& a, const Tensor& b);
// a where cond is non-zero, b elsewhere; the three shapes broadcast together. Unlike
// cond * a + (1 - cond) * b it never mixes in the other side (an infinity there gives no NaN).
Tensor where(const Tensor& cond, const Tensor& a, const Tensor& b);

// ---- Reductions.
// The minimum along `dim` and the first index that attains it (the counterpart of ops.h's max).
MaxResult min(const Tensor& a, int dim, bool keepdim = false);

// ---- Softmax over any axis (ops.h's softmax works on the last one, with an optional mask).
Tensor softmax(const Tensor& a, int dim);
Tensor log_softmax(const Tensor& a, int dim);

// ---- Matrix product with batch broadcasting.
// op(a) op(b) over the last two dimensions, every leading dimension broadcast as NumPy does:
// [2, 1, M, K] x [3, K, N] -> [2, 3, M, N]; a 2-D operand is one matrix shared by every batch.
// Both operands need at least two dimensions. (ops.h's matmul takes only 2-D, 3-D with an equal
// batch, and 3-D x 2-D; it is the kernel the shipped models use.)
Tensor broadcast_matmul(const Tensor& a, const Tensor& b, bool trans_a = false, bool trans_b = false);

}  // namespace grevit::tensor
