#include "tensor/indexing.h"

#include <algorithm>
#include <array>
#include <cstring>
#include <string>

#include "tensor/batched_gemm.h"

namespace grevit::tensor {

namespace {

void check_cpu(const Tensor& t, const char* op) {
  if (!t.defined()) throw ShapeError(std::string(op) + ": undefined tensor");
  if (t.device() != Device::CPU) throw ShapeError(std::string(op) + ": only the CPU device is implemented");
}

int normalise_dim(int dim, int ndim, const char* op) {
  const int d = dim < 0 ? dim + ndim : dim;
  if (d < 0 || d >= ndim)
    throw ShapeError(std::string(op) + ": dimension " + std::to_string(dim) + " out of range for " +
                     std::to_string(ndim) + "-d tensor");
  return d;
}

// a viewed along `dim` as [outer, len, inner].
struct Axis {
  int64_t outer = 1, len = 1, inner = 1;
};
Axis split_axis(const Shape& s, int d) {
  Axis ax;
  for (int i = 0; i < d; ++i) ax.outer *= s[static_cast<size_t>(i)];
  ax.len = s[static_cast<size_t>(d)];
  for (size_t i = static_cast<size_t>(d) + 1; i < s.size(); ++i) ax.inner *= s[i];
  return ax;
}

// Row-major strides of `shape` seen through the broadcast shape `out` (stride 0 where broadcast).
std::vector<int64_t> broadcast_strides(const Shape& shape, const Shape& out) {
  std::vector<int64_t> strides(out.size(), 0);
  int64_t stride = 1;
  for (int i = static_cast<int>(shape.size()) - 1, j = static_cast<int>(out.size()) - 1; i >= 0; --i, --j) {
    strides[static_cast<size_t>(j)] = shape[static_cast<size_t>(i)] == 1 ? 0 : stride;
    stride *= shape[static_cast<size_t>(i)];
  }
  return strides;
}

Shape broadcast_for(const Shape& a, const Shape& b, const char* op) {
  try {
    return broadcast_shapes(a, b);
  } catch (const ShapeError& e) {
    throw ShapeError(std::string(op) + ": " + e.what());
  }
}

// Walks the elements of `out_shape` in order, calling f(i, offsets) with each input's offset.
template <size_t N, typename F>
void walk_broadcast(const Shape& out_shape, const std::array<std::vector<int64_t>, N>& strides, F f) {
  const int nd = static_cast<int>(out_shape.size());
  const int64_t n = shape_numel(out_shape);
  std::vector<int64_t> idx(static_cast<size_t>(nd), 0);
  std::array<int64_t, N> at{};
  for (int64_t i = 0; i < n; ++i) {
    f(i, at);
    for (int d = nd - 1; d >= 0; --d) {
      const auto du = static_cast<size_t>(d);
      ++idx[du];
      for (size_t k = 0; k < N; ++k) at[k] += strides[k][du];
      if (idx[du] < out_shape[du]) break;
      for (size_t k = 0; k < N; ++k) at[k] -= strides[k][du] * idx[du];
      idx[du] = 0;
    }
  }
}

template <typename F>
Tensor compare(const Tensor& a, const Tensor& b, const char* op, F f) {
  check_cpu(a, op);
  check_cpu(b, op);
  const Shape out_shape = broadcast_for(a.shape(), b.shape(), op);
  Tensor out = Tensor::empty(out_shape);
  const float* x = a.data();
  const float* y = b.data();
  float* z = out.data();
  walk_broadcast<2>(out_shape, {broadcast_strides(a.shape(), out_shape), broadcast_strides(b.shape(), out_shape)},
                    [&](int64_t i, const std::array<int64_t, 2>& at) { z[i] = f(x[at[0]], y[at[1]]) ? 1.0f : 0.0f; });
  return out;
}

void check_indices(const std::vector<int64_t>& indices, int64_t len, const char* op, const Shape& shape, int dim) {
  for (size_t i = 0; i < indices.size(); ++i)
    if (indices[i] < 0 || indices[i] >= len)
      throw ShapeError(std::string(op) + ": index " + std::to_string(indices[i]) + " (entry " + std::to_string(i) +
                       ") out of range [0, " + std::to_string(len) + ") for dimension " + std::to_string(dim) +
                       " of " + shape_string(shape));
}

}  // namespace

std::vector<int> inverse_permutation(const std::vector<int>& dims) {
  const int n = static_cast<int>(dims.size());
  std::vector<int> inverse(dims.size(), -1);
  for (int i = 0; i < n; ++i) {
    const int d = normalise_dim(dims[static_cast<size_t>(i)], n, "inverse_permutation");
    if (inverse[static_cast<size_t>(d)] != -1)
      throw ShapeError("permute: dimension " + std::to_string(d) + " appears twice in the permutation");
    inverse[static_cast<size_t>(d)] = i;
  }
  return inverse;
}

Tensor permute(const Tensor& a, const std::vector<int>& dims) {
  check_cpu(a, "permute");
  const int nd = a.ndim();
  if (static_cast<int>(dims.size()) != nd)
    throw ShapeError("permute: " + std::to_string(dims.size()) + " dimensions given for the " + std::to_string(nd) +
                     "-d tensor " + shape_string(a.shape()));
  inverse_permutation(dims);  // validates: every dimension once
  std::vector<int> d(dims.size());
  for (size_t i = 0; i < dims.size(); ++i) d[i] = normalise_dim(dims[i], nd, "permute");
  Shape out_shape(dims.size());
  std::vector<int64_t> in_strides(dims.size()), src_strides(dims.size());
  int64_t stride = 1;
  for (int i = nd - 1; i >= 0; --i) {
    in_strides[static_cast<size_t>(i)] = stride;
    stride *= a.shape()[static_cast<size_t>(i)];
  }
  for (size_t i = 0; i < d.size(); ++i) {
    out_shape[i] = a.shape()[static_cast<size_t>(d[i])];
    src_strides[i] = in_strides[static_cast<size_t>(d[i])];
  }
  Tensor out = Tensor::empty(out_shape);
  const float* x = a.data();
  float* y = out.data();
  walk_broadcast<1>(out_shape, {src_strides}, [&](int64_t i, const std::array<int64_t, 1>& at) { y[i] = x[at[0]]; });
  return out;
}

Tensor index_select(const Tensor& a, int dim, const std::vector<int64_t>& indices) {
  check_cpu(a, "index_select");
  const int d = normalise_dim(dim, a.ndim(), "index_select");
  const Axis ax = split_axis(a.shape(), d);
  check_indices(indices, ax.len, "index_select", a.shape(), dim);
  Shape out_shape = a.shape();
  const auto count = static_cast<int64_t>(indices.size());
  out_shape[static_cast<size_t>(d)] = count;
  Tensor out = Tensor::empty(out_shape);
  const float* x = a.data();
  float* y = out.data();
  const auto row_bytes = static_cast<size_t>(ax.inner) * sizeof(float);
  for (int64_t o = 0; o < ax.outer; ++o)
    for (int64_t k = 0; k < count; ++k)
      std::memcpy(y + (o * count + k) * ax.inner, x + (o * ax.len + indices[static_cast<size_t>(k)]) * ax.inner,
                  row_bytes);
  return out;
}

Tensor index_add(const Shape& shape, int dim, const std::vector<int64_t>& indices, const Tensor& src) {
  check_cpu(src, "index_add");
  Tensor out = Tensor::zeros(shape);
  const int d = normalise_dim(dim, out.ndim(), "index_add");
  const Axis ax = split_axis(shape, d);
  check_indices(indices, ax.len, "index_add", shape, dim);
  Shape expected = shape;
  const auto count = static_cast<int64_t>(indices.size());
  expected[static_cast<size_t>(d)] = count;
  if (src.shape() != expected)
    throw ShapeError("index_add: source " + shape_string(src.shape()) + " must be " + shape_string(expected) +
                     " for " + std::to_string(count) + " indices into " + shape_string(shape));
  const float* x = src.data();
  float* y = out.data();
  for (int64_t o = 0; o < ax.outer; ++o)
    for (int64_t k = 0; k < count; ++k) {
      float* dst = y + (o * ax.len + indices[static_cast<size_t>(k)]) * ax.inner;
      const float* from = x + (o * count + k) * ax.inner;
      for (int64_t i = 0; i < ax.inner; ++i) dst[i] += from[i];
    }
  return out;
}

Tensor greater(const Tensor& a, const Tensor& b) {
  return compare(a, b, "greater", [](float x, float y) { return x > y; });
}
Tensor less(const Tensor& a, const Tensor& b) {
  return compare(a, b, "less", [](float x, float y) { return x < y; });
}
Tensor equal(const Tensor& a, const Tensor& b) {
  return compare(a, b, "equal", [](float x, float y) { return x == y; });
}

Tensor where(const Tensor& cond, const Tensor& a, const Tensor& b) {
  check_cpu(cond, "where");
  check_cpu(a, "where");
  check_cpu(b, "where");
  const Shape out_shape = broadcast_for(broadcast_for(cond.shape(), a.shape(), "where"), b.shape(), "where");
  Tensor out = Tensor::empty(out_shape);
  const float* c = cond.data();
  const float* x = a.data();
  const float* y = b.data();
  float* z = out.data();
  walk_broadcast<3>(out_shape,
                    {broadcast_strides(cond.shape(), out_shape), broadcast_strides(a.shape(), out_shape),
                     broadcast_strides(b.shape(), out_shape)},
                    [&](int64_t i, const std::array<int64_t, 3>& at) { z[i] = c[at[0]] != 0.0f ? x[at[1]] : y[at[2]]; });
  return out;
}

MaxResult min(const Tensor& a, int dim, bool keepdim) {
  check_cpu(a, "min");
  normalise_dim(dim, a.ndim(), "min");
  // min(a) = -max(-a), with the same first index of the extremum.
  MaxResult r = max(neg(a), dim, keepdim);
  r.values = neg(r.values);
  return r;
}

Tensor softmax(const Tensor& a, int dim) {
  check_cpu(a, "softmax");
  const int d = normalise_dim(dim, a.ndim(), "softmax");
  if (d == a.ndim() - 1) return softmax(a, Tensor());
  return transpose(softmax(transpose(a, d, -1), Tensor()), d, -1);
}

Tensor log_softmax(const Tensor& a, int dim) {
  check_cpu(a, "log_softmax");
  const int d = normalise_dim(dim, a.ndim(), "log_softmax");
  if (d == a.ndim() - 1) return log_softmax(a, Tensor());
  return transpose(log_softmax(transpose(a, d, -1), Tensor()), d, -1);
}

Tensor broadcast_matmul(const Tensor& a, const Tensor& b, bool trans_a, bool trans_b) {
  check_cpu(a, "broadcast_matmul");
  check_cpu(b, "broadcast_matmul");
  if (a.ndim() < 2 || b.ndim() < 2)
    throw ShapeError("broadcast_matmul: both operands need at least two dimensions, got " + shape_string(a.shape()) +
                     " x " + shape_string(b.shape()));
  const int64_t M = trans_a ? a.dim(-1) : a.dim(-2), Ka = trans_a ? a.dim(-2) : a.dim(-1);
  const int64_t Kb = trans_b ? b.dim(-1) : b.dim(-2), N = trans_b ? b.dim(-2) : b.dim(-1);
  if (Ka != Kb)
    throw ShapeError("broadcast_matmul: shapes " + shape_string(a.shape()) + (trans_a ? "^T" : "") + " x " +
                     shape_string(b.shape()) + (trans_b ? "^T" : "") + " do not match (inner sizes " +
                     std::to_string(Ka) + " and " + std::to_string(Kb) + ")");
  const Shape batch_a(a.shape().begin(), a.shape().end() - 2), batch_b(b.shape().begin(), b.shape().end() - 2);
  const Shape batch = broadcast_for(batch_a, batch_b, "broadcast_matmul");
  Shape out_shape = batch;
  out_shape.push_back(M);
  out_shape.push_back(N);
  Tensor out = Tensor::empty(out_shape);
  const int64_t batches = shape_numel(batch);
  // Offsets of each batch's matrix in a and b, in matrices (the walk is cheap beside the products).
  std::vector<int64_t> offset_a(static_cast<size_t>(batches)), offset_b(static_cast<size_t>(batches));
  walk_broadcast<2>(batch, {broadcast_strides(batch_a, batch), broadcast_strides(batch_b, batch)},
                    [&](int64_t i, const std::array<int64_t, 2>& at) {
                      offset_a[static_cast<size_t>(i)] = at[0];
                      offset_b[static_cast<size_t>(i)] = at[1];
                    });
  batched_gemm(a.data(), b.data(), out.data(), offset_a.data(), offset_b.data(), batches, M, N, Ka, trans_a, trans_b);
  return out;
}

}  // namespace grevit::tensor
