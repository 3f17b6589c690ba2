// The tensor ops, compiled once per instruction set (tensor/cpu_isa.h): the build system defines
// GREVIT_ISA_NS (isa_baseline, isa_avx2, isa_avx512), the namespace of this build's functions,
// and renames Eigen's namespace to match, so no inline function of Eigen compiled for one
// instruction set can be linked into another build's code. tensor/ops_dispatch.cpp defines the
// public functions of ops.h on top. This file does not include ops.h: with its declarations in
// view, an unqualified call here would find both this build's function and the public one.
#ifndef GREVIT_ISA_NS
#error "tensor/ops.cpp is compiled once per instruction set by grevit_add_isa_sources (cmake/GrevitIsa.cmake)"
#endif

#include <omp.h>

// Eigen never threads a product itself: every product here runs inside a parallel region of
// ours (or a chunk of autograd::batch_parallel), which decides the threads. Left to itself,
// Eigen would open its own region wherever ours is inactive (a nested one, or one whose `if`
// clause is false) and switch to its parallel GEMM there.
#define EIGEN_DONT_PARALLELIZE
// GCC 12 reports false uninitialized warnings inside its own AVX-512 intrinsic headers (the
// _mm512_undefined_ps() idiom) once inlined; the suppression covers only those headers' lines,
// which Eigen includes first.
#pragma GCC diagnostic push
#if !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <Eigen/Core>
#include <unsupported/Eigen/SpecialFunctions>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif
#pragma GCC diagnostic pop
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "tensor/gemm_bf16.h"
#include "tensor/parallel.h"
#include "tensor/op_results.h"
#include "tensor/tensor.h"

namespace grevit::tensor::GREVIT_ISA_NS {

#define GREVIT_TENSOR_OP(R, N, P, A) R N P;
#include "tensor/ops_list.h"
#undef GREVIT_TENSOR_OP

namespace {

using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using ConstMapMatrix = Eigen::Map<const RowMatrix>;
using MutMapMatrix = Eigen::Map<RowMatrix>;

// Below this many elements a loop runs on one thread: forking costs more than it saves, and on a
// shared machine each region's closing barrier can wait a whole time slice for a descheduled
// thread (a loop this size takes tens of microseconds on one core).
constexpr int64_t kParallelGrain = int64_t{1} << 17;

// The device seam: every kernel below is a CPU kernel; a tensor on another device must not reach it.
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

template <typename F>
Tensor unary(const Tensor& a, const char* op, F f) {
  check_cpu(a, op);
  Tensor out = Tensor::empty(a.shape());
  const float* x = a.data();
  float* y = out.data();
  const int64_t n = a.numel();
  parallel_for(n, n > kParallelGrain, [&](int64_t i) {
    y[i] = f(x[i]);
  });
  return out;
}

// Broadcast strides of `shape` seen as `out` (leading dims padded; broadcast dims stride 0).
std::vector<int64_t> broadcast_strides(const Shape& shape, const Shape& out) {
  std::vector<int64_t> strides(out.size(), 0);
  int64_t stride = 1;
  for (int i = static_cast<int>(shape.size()) - 1, j = static_cast<int>(out.size()) - 1; i >= 0; --i, --j) {
    strides[static_cast<size_t>(j)] = shape[static_cast<size_t>(i)] == 1 ? 0 : stride;
    stride *= shape[static_cast<size_t>(i)];
  }
  return strides;
}

bool is_suffix(const Shape& small, const Shape& big) {
  if (small.size() > big.size()) return false;
  return std::equal(small.begin(), small.end(), big.end() - static_cast<std::ptrdiff_t>(small.size()));
}

// broadcast_shapes, with the op named in the error (the header promises it).
Shape broadcast_shapes_for(const Shape& a, const Shape& b, const char* op) {
  try {
    return broadcast_shapes(a, b);
  } catch (const ShapeError& e) {
    throw ShapeError(std::string(op) + ": " + e.what());
  }
}

template <typename F>
Tensor binary(const Tensor& a, const Tensor& b, const char* op, F f) {
  check_cpu(a, op);
  check_cpu(b, op);
  const Shape out_shape = broadcast_shapes_for(a.shape(), b.shape(), op);
  Tensor out = Tensor::empty(out_shape);
  const float* x = a.data();
  const float* y = b.data();
  float* z = out.data();
  const int64_t n = out.numel();
  if (a.shape() == b.shape()) {
    parallel_for(n, n > kParallelGrain, [&](int64_t i) {
      z[i] = f(x[i], y[i]);
    });
  } else if (b.numel() == 1 && a.shape() == out_shape) {
    const float s = y[0];
    parallel_for(n, n > kParallelGrain, [&](int64_t i) {
      z[i] = f(x[i], s);
    });
  } else if (a.numel() == 1 && b.shape() == out_shape) {
    const float s = x[0];
    parallel_for(n, n > kParallelGrain, [&](int64_t i) {
      z[i] = f(s, y[i]);
    });
  } else if (a.shape() == out_shape && is_suffix(b.shape(), out_shape)) {
    // b repeats over the leading dimensions of a (bias-like).
    const int64_t inner = b.numel(), outer = n / std::max<int64_t>(inner, 1);
    parallel_for(outer, n > kParallelGrain, [&](int64_t r) {
      for (int64_t i = 0; i < inner; ++i) z[r * inner + i] = f(x[r * inner + i], y[i]);
    });
  } else if (b.shape() == out_shape && is_suffix(a.shape(), out_shape)) {
    const int64_t inner = a.numel(), outer = n / std::max<int64_t>(inner, 1);
    parallel_for(outer, n > kParallelGrain, [&](int64_t r) {
      for (int64_t i = 0; i < inner; ++i) z[r * inner + i] = f(x[i], y[r * inner + i]);
    });
  } else {
    // General case: walk the output with an index counter over broadcast strides.
    const auto sa = broadcast_strides(a.shape(), out_shape);
    const auto sb = broadcast_strides(b.shape(), out_shape);
    const int nd = static_cast<int>(out_shape.size());
    std::vector<int64_t> idx(static_cast<size_t>(nd), 0);
    int64_t ia = 0, ib = 0;
    for (int64_t i = 0; i < n; ++i) {
      z[i] = f(x[ia], y[ib]);
      for (int d = nd - 1; d >= 0; --d) {
        const auto du = static_cast<size_t>(d);
        ++idx[du];
        ia += sa[du];
        ib += sb[du];
        if (idx[du] < out_shape[du]) break;
        ia -= sa[du] * idx[du];
        ib -= sb[du] * idx[du];
        idx[du] = 0;
      }
    }
  }
  return out;
}

// Split [0, n) into fixed chunks so that reductions do not depend on the thread count.
constexpr int64_t kRowChunk = 256;

}  // namespace

Shape broadcast_shapes(const Shape& a, const Shape& b) {
  const size_t n = std::max(a.size(), b.size());
  Shape out(n);
  for (size_t i = 0; i < n; ++i) {
    const int64_t da = i < n - a.size() ? 1 : a[i - (n - a.size())];
    const int64_t db = i < n - b.size() ? 1 : b[i - (n - b.size())];
    if (da != db && da != 1 && db != 1)
      throw ShapeError("cannot broadcast shapes " + shape_string(a) + " and " + shape_string(b));
    out[i] = da == 1 ? db : da;
  }
  return out;
}

Tensor add(const Tensor& a, const Tensor& b) { return binary(a, b, "add", [](float x, float y) { return x + y; }); }
Tensor sub(const Tensor& a, const Tensor& b) { return binary(a, b, "sub", [](float x, float y) { return x - y; }); }
Tensor mul(const Tensor& a, const Tensor& b) { return binary(a, b, "mul", [](float x, float y) { return x * y; }); }
Tensor div(const Tensor& a, const Tensor& b) { return binary(a, b, "div", [](float x, float y) { return x / y; }); }
Tensor maximum(const Tensor& a, const Tensor& b) {
  return binary(a, b, "maximum", [](float x, float y) { return x > y ? x : y; });
}
Tensor minimum(const Tensor& a, const Tensor& b) {
  return binary(a, b, "minimum", [](float x, float y) { return x < y ? x : y; });
}
Tensor add_scalar(const Tensor& a, float s) { return unary(a, "add_scalar", [s](float x) { return x + s; }); }
Tensor mul_scalar(const Tensor& a, float s) { return unary(a, "mul_scalar", [s](float x) { return x * s; }); }
Tensor neg(const Tensor& a) { return unary(a, "neg", [](float x) { return -x; }); }
Tensor exp(const Tensor& a) { return unary(a, "exp", [](float x) { return std::exp(x); }); }
Tensor log(const Tensor& a) { return unary(a, "log", [](float x) { return std::log(x); }); }
Tensor sqrt(const Tensor& a) { return unary(a, "sqrt", [](float x) { return std::sqrt(x); }); }
Tensor tanh(const Tensor& a) { return unary(a, "tanh", [](float x) { return std::tanh(x); }); }
Tensor sigmoid(const Tensor& a) {
  return unary(a, "sigmoid", [](float x) { return 1.0f / (1.0f + std::exp(-x)); });
}
Tensor relu(const Tensor& a) { return unary(a, "relu", [](float x) { return x > 0.0f ? x : 0.0f; }); }
Tensor abs(const Tensor& a) { return unary(a, "abs", [](float x) { return std::fabs(x); }); }
Tensor clamp(const Tensor& a, float lo, float hi) {
  return unary(a, "clamp", [lo, hi](float x) { return x < lo ? lo : (x > hi ? hi : x); });
}
Tensor pow(const Tensor& a, float e) { return unary(a, "pow", [e](float x) { return std::pow(x, e); }); }

namespace {
constexpr float kInvSqrt2 = 0.70710678118654752f;
constexpr float kInvSqrt2Pi = 0.39894228040143268f;
}  // namespace

namespace {

// GELU runs over every MLP activation of the critic, so it goes through Eigen's vectorised erf
// and exp (a rational approximation accurate to a few ulp) in cache-sized chunks, instead of
// libm's scalar erff.
constexpr int64_t kVectorChunk = 4096;
using ArrayMap = Eigen::Map<Eigen::ArrayXf>;
using ConstArrayMap = Eigen::Map<const Eigen::ArrayXf>;

}  // namespace

Tensor gelu(const Tensor& a) {
  check_cpu(a, "gelu");
  Tensor out = Tensor::empty(a.shape());
  const int64_t n = a.numel(), chunks = (n + kVectorChunk - 1) / kVectorChunk;
  const float* x = a.data();
  float* y = out.data();
  parallel_for(chunks, n > kParallelGrain, [&](int64_t c) {
    const int64_t at = c * kVectorChunk, len = std::min(kVectorChunk, n - at);
    ConstArrayMap v(x + at, len);
    ArrayMap(y + at, len) = 0.5f * v * (1.0f + (v * kInvSqrt2).erf());
  });
  return out;
}

Tensor gelu_backward(const Tensor& x, const Tensor& grad) {
  check_cpu(x, "gelu_backward");
  check_cpu(grad, "gelu_backward");
  if (x.shape() != grad.shape())
    throw ShapeError("gelu_backward: shapes " + shape_string(x.shape()) + " and " + shape_string(grad.shape()) +
                     " differ");
  Tensor out = Tensor::empty(x.shape());
  const int64_t n = x.numel(), chunks = (n + kVectorChunk - 1) / kVectorChunk;
  const float* px = x.data();
  const float* pg = grad.data();
  float* py = out.data();
  parallel_for(chunks, n > kParallelGrain, [&](int64_t c) {
    const int64_t at = c * kVectorChunk, len = std::min(kVectorChunk, n - at);
    ConstArrayMap v(px + at, len), g(pg + at, len);
    const Eigen::ArrayXf cdf = 0.5f * (1.0f + (v * kInvSqrt2).erf());
    const Eigen::ArrayXf pdf = kInvSqrt2Pi * (-0.5f * v.square()).exp();
    ArrayMap(py + at, len) = g * (cdf + v * pdf);
  });
  return out;
}

Tensor relu_backward(const Tensor& x, const Tensor& grad) {
  return binary(x, grad, "relu_backward", [](float v, float g) { return v > 0.0f ? g : 0.0f; });
}

Tensor sum_to_shape(const Tensor& a, const Shape& shape) {
  check_cpu(a, "sum_to_shape");
  if (a.shape() == shape) return a;
  const Shape& out_shape = a.shape();
  if (broadcast_shapes_for(shape, out_shape, "sum_to_shape") != out_shape)
    throw ShapeError("sum_to_shape: " + shape_string(shape) + " does not broadcast to " + shape_string(out_shape));
  Tensor out = Tensor::zeros(shape);
  float* o = out.data();
  const float* x = a.data();
  const int64_t n = a.numel();
  if (is_suffix(shape, out_shape)) {
    // Sum over leading rows: fixed chunks, partial sums added in order (thread-count independent).
    const int64_t inner = out.numel(), outer = n / std::max<int64_t>(inner, 1);
    const int64_t chunks = (outer + kRowChunk - 1) / kRowChunk;
    std::vector<float> partial(static_cast<size_t>(chunks * inner), 0.0f);
    parallel_for(chunks, n > kParallelGrain, [&](int64_t c) {
      float* p = partial.data() + c * inner;
      for (int64_t r = c * kRowChunk; r < std::min(outer, (c + 1) * kRowChunk); ++r)
        for (int64_t i = 0; i < inner; ++i) p[i] += x[r * inner + i];
    });
    for (int64_t c = 0; c < chunks; ++c)
      for (int64_t i = 0; i < inner; ++i) o[i] += partial[static_cast<size_t>(c * inner + i)];
    return out;
  }
  const auto so = broadcast_strides(shape, out_shape);
  const int nd = static_cast<int>(out_shape.size());
  std::vector<int64_t> idx(static_cast<size_t>(nd), 0);
  int64_t io = 0;
  for (int64_t i = 0; i < n; ++i) {
    o[io] += x[i];
    for (int d = nd - 1; d >= 0; --d) {
      const auto du = static_cast<size_t>(d);
      ++idx[du];
      io += so[du];
      if (idx[du] < out_shape[du]) break;
      io -= so[du] * idx[du];
      idx[du] = 0;
    }
  }
  return out;
}

namespace {

// View a along `dim` as [outer, len, inner].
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

Shape reduced_shape(const Shape& s, int d, bool keepdim) {
  Shape out = s;
  if (keepdim)
    out[static_cast<size_t>(d)] = 1;
  else
    out.erase(out.begin() + d);
  return out;
}

}  // namespace

Tensor sum(const Tensor& a, int dim, bool keepdim) {
  check_cpu(a, "sum");
  const int d = normalise_dim(dim, a.ndim(), "sum");
  const Axis ax = split_axis(a.shape(), d);
  Tensor out = Tensor::empty(reduced_shape(a.shape(), d, keepdim));
  const float* x = a.data();
  float* y = out.data();
  parallel_for(ax.outer, a.numel() > kParallelGrain, [&](int64_t o) {
    float* row = y + o * ax.inner;
    std::fill_n(row, ax.inner, 0.0f);
    for (int64_t l = 0; l < ax.len; ++l) {
      const float* src = x + (o * ax.len + l) * ax.inner;
      for (int64_t i = 0; i < ax.inner; ++i) row[i] += src[i];
    }
  });
  return out;
}

Tensor mean(const Tensor& a, int dim, bool keepdim) {
  const int d = normalise_dim(dim, a.ndim(), "mean");
  const int64_t len = a.shape()[static_cast<size_t>(d)];
  if (len == 0) throw ShapeError("mean: empty dimension in " + shape_string(a.shape()));
  return mul_scalar(sum(a, dim, keepdim), 1.0f / static_cast<float>(len));
}

Tensor sum_all(const Tensor& a) {
  check_cpu(a, "sum_all");
  // Chunked double accumulation: accurate and independent of the thread count.
  const int64_t n = a.numel(), chunk = 4096, chunks = (n + chunk - 1) / chunk;
  std::vector<double> partial(static_cast<size_t>(std::max<int64_t>(chunks, 1)), 0.0);
  const float* x = a.data();
  parallel_for(chunks, n > kParallelGrain, [&](int64_t c) {
    double s = 0.0;
    for (int64_t i = c * chunk; i < std::min(n, (c + 1) * chunk); ++i) s += x[i];
    partial[static_cast<size_t>(c)] = s;
  });
  double total = 0.0;
  for (double p : partial) total += p;
  return Tensor::scalar(static_cast<float>(total));
}

Tensor mean_all(const Tensor& a) {
  if (a.numel() == 0) throw ShapeError("mean_all: empty tensor");
  return Tensor::scalar(sum_all(a).item() / static_cast<float>(a.numel()));
}

MaxResult max(const Tensor& a, int dim, bool keepdim) {
  check_cpu(a, "max");
  const int d = normalise_dim(dim, a.ndim(), "max");
  const Axis ax = split_axis(a.shape(), d);
  if (ax.len == 0) throw ShapeError("max: empty dimension in " + shape_string(a.shape()));
  MaxResult r{Tensor::empty(reduced_shape(a.shape(), d, keepdim)),
              std::vector<int64_t>(static_cast<size_t>(ax.outer * ax.inner))};
  const float* x = a.data();
  float* y = r.values.data();
  for (int64_t o = 0; o < ax.outer; ++o)
    for (int64_t i = 0; i < ax.inner; ++i) {
      int64_t best = 0;
      float v = x[o * ax.len * ax.inner + i];
      for (int64_t l = 1; l < ax.len; ++l) {
        const float c = x[(o * ax.len + l) * ax.inner + i];
        if (c > v) {
          v = c;
          best = l;
        }
      }
      y[o * ax.inner + i] = v;
      r.indices[static_cast<size_t>(o * ax.inner + i)] = best;
    }
  return r;
}

namespace {

// Shared by softmax and log_softmax. mask entry 0 = masked.
Tensor masked_softmax_impl(const Tensor& a, const Tensor& mask, bool log_form) {
  const char* op = log_form ? "log_softmax" : "softmax";
  check_cpu(a, op);
  if (a.ndim() == 0) throw ShapeError(std::string(op) + ": needs at least one dimension");
  const int64_t n = a.dim(-1), rows = n == 0 ? 0 : a.numel() / n;
  int64_t mask_rows = 0;
  if (mask.defined()) {
    check_cpu(mask, op);
    if (!is_suffix(mask.shape(), a.shape()) || mask.ndim() == 0)
      throw ShapeError(std::string(op) + ": mask shape " + shape_string(mask.shape()) +
                       " must equal the trailing dimensions of " + shape_string(a.shape()));
    mask_rows = mask.numel() / n;
  }
  Tensor out = Tensor::empty(a.shape());
  const float* x = a.data();
  const float* m = mask.defined() ? mask.data() : nullptr;
  float* y = out.data();
  constexpr float kNegInf = -std::numeric_limits<float>::infinity();
  parallel_for(rows, a.numel() > kParallelGrain, [&](int64_t r) {
    const float* xr = x + r * n;
    const float* mr = m ? m + (r % mask_rows) * n : nullptr;
    float* yr = y + r * n;
    float mx = kNegInf;
    for (int64_t i = 0; i < n; ++i)
      if (!mr || mr[i] != 0.0f) mx = std::max(mx, xr[i]);
    if (mx == kNegInf) {  // empty row: nothing allowed
      std::fill_n(yr, n, log_form ? kNegInf : 0.0f);
      return;
    }
    float s = 0.0f;
    for (int64_t i = 0; i < n; ++i) {
      const float e = (!mr || mr[i] != 0.0f) ? std::exp(xr[i] - mx) : 0.0f;
      yr[i] = e;
      s += e;
    }
    if (log_form) {
      const float lse = mx + std::log(s);
      for (int64_t i = 0; i < n; ++i) yr[i] = (!mr || mr[i] != 0.0f) ? xr[i] - lse : kNegInf;
    } else {
      const float inv = 1.0f / s;
      for (int64_t i = 0; i < n; ++i) yr[i] *= inv;
    }
  });
  return out;
}

}  // namespace

Tensor softmax(const Tensor& a, const Tensor& mask) { return masked_softmax_impl(a, mask, false); }
Tensor log_softmax(const Tensor& a, const Tensor& mask) { return masked_softmax_impl(a, mask, true); }

Tensor softmax_backward(const Tensor& y, const Tensor& dy) {
  check_cpu(y, "softmax_backward");
  check_cpu(dy, "softmax_backward");
  if (y.shape() != dy.shape()) throw ShapeError("softmax_backward: shape mismatch");
  const int64_t n = y.dim(-1), rows = n == 0 ? 0 : y.numel() / n;
  Tensor dx = Tensor::empty(y.shape());
  const float* py = y.data();
  const float* pg = dy.data();
  float* pd = dx.data();
  parallel_for(rows, y.numel() > kParallelGrain, [&](int64_t r) {
    float dot = 0.0f;
    for (int64_t i = 0; i < n; ++i) dot += py[r * n + i] * pg[r * n + i];
    for (int64_t i = 0; i < n; ++i) pd[r * n + i] = py[r * n + i] * (pg[r * n + i] - dot);
  });
  return dx;
}

Tensor log_softmax_backward(const Tensor& y, const Tensor& dy) {
  check_cpu(y, "log_softmax_backward");
  check_cpu(dy, "log_softmax_backward");
  if (y.shape() != dy.shape()) throw ShapeError("log_softmax_backward: shape mismatch");
  const int64_t n = y.dim(-1), rows = n == 0 ? 0 : y.numel() / n;
  Tensor dx = Tensor::empty(y.shape());
  const float* py = y.data();
  const float* pg = dy.data();
  float* pd = dx.data();
  constexpr float kNegInf = -std::numeric_limits<float>::infinity();
  parallel_for(rows, y.numel() > kParallelGrain, [&](int64_t r) {
    float s = 0.0f;
    for (int64_t i = 0; i < n; ++i)
      if (py[r * n + i] != kNegInf) s += pg[r * n + i];
    for (int64_t i = 0; i < n; ++i) {
      const float v = py[r * n + i];
      pd[r * n + i] = v == kNegInf ? 0.0f : pg[r * n + i] - std::exp(v) * s;
    }
  });
  return dx;
}

// ---- Matrix products.

namespace {

// C[M,N] = op(A) op(B) for row-major buffers; lda/ldb are the row lengths as stored.
void gemm(const float* A, const float* B, float* C, int64_t M, int64_t N, int64_t K, bool ta, bool tb) {
  MutMapMatrix c(C, M, N);
  if (!ta && !tb)
    c.noalias() = ConstMapMatrix(A, M, K) * ConstMapMatrix(B, K, N);
  else if (!ta && tb)
    c.noalias() = ConstMapMatrix(A, M, K) * ConstMapMatrix(B, N, K).transpose();
  else if (ta && !tb)
    c.noalias() = ConstMapMatrix(A, K, M).transpose() * ConstMapMatrix(B, K, N);
  else
    c.noalias() = ConstMapMatrix(A, K, M).transpose() * ConstMapMatrix(B, N, K).transpose();
}

// One product split into row blocks across our own threads. Every Eigen product in this file
// runs inside an OpenMP region of ours, where Eigen stays single-threaded: its own threaded GEMM
// synchronises by spinning, which collapses when the machine is oversubscribed, and fixed row
// blocks keep results independent of the thread count.
void gemm_rows_parallel(const float* A, const float* B, float* C, int64_t M, int64_t N, int64_t K, bool ta, bool tb) {
  const int64_t row_block = 512, blocks = (M + row_block - 1) / row_block;
  parallel_for(blocks, true, [&](int64_t blk) {
    const int64_t r0 = blk * row_block, rows = std::min(row_block, M - r0);
    MutMapMatrix c(C + r0 * N, rows, N);
    if (!ta && !tb)
      c.noalias() = ConstMapMatrix(A + r0 * K, rows, K) * ConstMapMatrix(B, K, N);
    else if (!ta && tb)
      c.noalias() = ConstMapMatrix(A + r0 * K, rows, K) * ConstMapMatrix(B, N, K).transpose();
    else if (ta && !tb)
      c.noalias() = ConstMapMatrix(A, K, M).middleCols(r0, rows).transpose() * ConstMapMatrix(B, K, N);
    else
      c.noalias() = ConstMapMatrix(A, K, M).middleCols(r0, rows).transpose() * ConstMapMatrix(B, N, K).transpose();
  });
}

}  // namespace

Tensor matmul(const Tensor& a, const Tensor& b, bool trans_a, bool trans_b) {
  check_cpu(a, "matmul");
  check_cpu(b, "matmul");
  const bool batched = a.ndim() == 3;
  if (!((a.ndim() == 2 && b.ndim() == 2) || (a.ndim() == 3 && (b.ndim() == 3 || b.ndim() == 2))))
    throw ShapeError("matmul: unsupported shapes " + shape_string(a.shape()) + " x " + shape_string(b.shape()));
  const int64_t M = trans_a ? a.dim(-1) : a.dim(-2), Ka = trans_a ? a.dim(-2) : a.dim(-1);
  const int64_t Kb = trans_b ? b.dim(-1) : b.dim(-2), N = trans_b ? b.dim(-2) : b.dim(-1);
  if (Ka != Kb || (batched && b.ndim() == 3 && a.dim(0) != b.dim(0)))
    throw ShapeError("matmul: shapes " + shape_string(a.shape()) + (trans_a ? "^T" : "") + " x " +
                     shape_string(b.shape()) + (trans_b ? "^T" : "") + " do not match");
  if (!batched) {
    Tensor out = Tensor::empty({M, N});
    gemm_rows_parallel(a.data(), b.data(), out.data(), M, N, Ka, trans_a, trans_b);
    return out;
  }
  const int64_t B = a.dim(0);
  Tensor out = Tensor::empty({B, M, N});
  const int64_t sa = M * Ka, sb = b.ndim() == 3 ? Kb * N : 0, so = M * N;
  if (B >= omp_get_max_threads()) {
    parallel_for(B, true, [&](int64_t i) {
      gemm(a.data() + i * sa, b.data() + i * sb, out.data() + i * so, M, N, Ka, trans_a, trans_b);
    });
  } else {
    for (int64_t i = 0; i < B; ++i)
      gemm_rows_parallel(a.data() + i * sa, b.data() + i * sb, out.data() + i * so, M, N, Ka, trans_a, trans_b);
  }
  return out;
}

void batched_gemm(const float* a, const float* b, float* out, const int64_t* offset_a, const int64_t* offset_b,
                  int64_t batches, int64_t M, int64_t N, int64_t K, bool trans_a, bool trans_b) {
  const int64_t size_a = M * K, size_b = K * N;
  parallel_for(batches, batches > 1 && M * N * K * batches > (int64_t{1} << 18), [&](int64_t i) {
    gemm(a + offset_a[i] * size_a, b + offset_b[i] * size_b, out + i * M * N, M, N, K, trans_a, trans_b);
  });
}

namespace {

// Rows per block in linear(): a block's input and output (about 512 KiB) stay in L2, and the
// weights are packed once per block, so a block is as tall as that budget allows.
// The block count is then rounded up to a multiple of the thread count and the rows shared out
// evenly: at 3,200 rows (a TAC batch's taken orientations) five 672-row blocks on two threads
// left one thread idle a third of the time. A row's arithmetic does not depend on the blocking
// (the GEMM's sum over the input features runs in one order whatever the rows around it), so
// results stay the same on any thread count.
int64_t linear_row_block(int64_t rows_total, int64_t in, int64_t out) {
  const int64_t cap = std::clamp<int64_t>((int64_t{128} << 10) / std::max<int64_t>(std::max(in, out), 1) / 16 * 16,
                                          256, 4096);
  // Inside a parallel region (a chunk of autograd::batch_parallel) the blocks run on this thread.
  const int64_t threads = omp_in_parallel() ? 1 : std::max(1, omp_get_max_threads());
  int64_t blocks = (rows_total + cap - 1) / cap;
  blocks = (blocks + threads - 1) / threads * threads;
  const int64_t rows = (rows_total + blocks - 1) / std::max<int64_t>(blocks, 1);
  return std::clamp<int64_t>((rows + 15) / 16 * 16, 16, cap);
}

void check_linear(const Tensor& x, const Tensor& w, const Tensor& b, const char* op) {
  check_cpu(x, op);
  check_cpu(w, op);
  if (w.ndim() != 2 || x.ndim() < 1 || x.dim(-1) != w.dim(1))
    throw ShapeError(std::string(op) + ": input " + shape_string(x.shape()) + " and weight " +
                     shape_string(w.shape()) + " do not match (weight is [out, in])");
  if (b.defined() && (b.ndim() != 1 || b.dim(0) != w.dim(0)))
    throw ShapeError(std::string(op) + ": bias " + shape_string(b.shape()) + " must be [" +
                     std::to_string(w.dim(0)) + "]");
}

}  // namespace

Tensor linear(const Tensor& x, const Tensor& weight, const Tensor& bias, const Tensor& residual) {
  check_linear(x, weight, bias, "linear");
  const int64_t K = weight.dim(1), N = weight.dim(0), M = x.numel() / std::max<int64_t>(K, 1);
  Shape out_shape = x.shape();
  out_shape.back() = N;
  if (residual.defined()) {
    check_cpu(residual, "linear");
    if (residual.shape() != out_shape)
      throw ShapeError("linear: residual " + shape_string(residual.shape()) + " must have the output's shape " +
                       shape_string(out_shape));
  }
  const float* pr = residual.defined() ? residual.data() : nullptr;
  Tensor out = Tensor::empty(out_shape);
  const int64_t row_block = linear_row_block(M, K, N), blocks = (M + row_block - 1) / row_block;
  const float* px = x.data();
  const float* pw = weight.data();
  const float* pb = bias.defined() ? bias.data() : nullptr;
  float* py = out.data();
  if (linear_precision() == LinearPrecision::bf16) {
    const Bf16Pairs wt = pack_bf16_pairs(pw, K, N, 1, K);  // B(k, n) = W(n, k), packed once per call
    parallel_for(blocks, true, [&](int64_t blk) {
      const int64_t r0 = blk * row_block, rows = std::min(row_block, M - r0);
      // The bias and the residual are added as each tile is stored: one pass over the output.
      gemm_bf16_rows(rows, px + r0 * K, K, wt, py + r0 * N, N, false, pb, pr ? pr + r0 * N : nullptr, N);
    });
    return out;
  }
  ConstMapMatrix W(pw, N, K);
  parallel_for(blocks, true, [&](int64_t blk) {
    const int64_t r0 = blk * row_block, rows = std::min(row_block, M - r0);
    MutMapMatrix Y(py + r0 * N, rows, N);
    // Starting from the bias (and the residual) and accumulating replaces both the GEMM's zero
    // fill and a bias pass (and the residual add).
    if (pr) {
      Y = ConstMapMatrix(pr + r0 * N, rows, N);
      if (pb) Y.rowwise() += Eigen::Map<const Eigen::RowVectorXf>(pb, N);
      Y.noalias() += ConstMapMatrix(px + r0 * K, rows, K) * W.transpose();
    } else if (pb) {
      Y.rowwise() = Eigen::Map<const Eigen::RowVectorXf>(pb, N);
      Y.noalias() += ConstMapMatrix(px + r0 * K, rows, K) * W.transpose();
    } else {
      Y.noalias() = ConstMapMatrix(px + r0 * K, rows, K) * W.transpose();
    }
  });
  return out;
}

LinearGrads linear_backward(const Tensor& x, const Tensor& weight, const Tensor& dy, bool need_dx, bool has_bias) {
  check_linear(x, weight, Tensor(), "linear_backward");
  check_cpu(dy, "linear_backward");
  const int64_t K = weight.dim(1), N = weight.dim(0), M = x.numel() / std::max<int64_t>(K, 1);
  if (dy.numel() != M * N) throw ShapeError("linear_backward: output gradient has the wrong size");
  LinearGrads g;
  const float* px = x.data();
  const float* pg = dy.data();
  // bf16 products (tensor/gemm_bf16.h) run in the same blocks and chunks, so they are as
  // independent of the thread count.
  const bool bf16 = linear_precision() == LinearPrecision::bf16;
  ConstMapMatrix W(weight.data(), N, K);
  if (need_dx) {
    g.dx = Tensor::empty(x.shape());
    float* pdx = g.dx.data();
    const int64_t row_block = linear_row_block(M, K, N), blocks = (M + row_block - 1) / row_block;
    const Bf16Pairs w_pairs = bf16 ? pack_bf16_pairs(weight.data(), N, K, K, 1) : Bf16Pairs{};  // B(n, k) = W(n, k)
    parallel_for(blocks, true, [&](int64_t blk) {
      const int64_t r0 = blk * row_block, rows = std::min(row_block, M - r0);
      if (bf16)
        gemm_bf16_rows(rows, pg + r0 * N, N, w_pairs, pdx + r0 * K, K, false);
      else
        MutMapMatrix(pdx + r0 * K, rows, K).noalias() = ConstMapMatrix(pg + r0 * N, rows, N) * W;
    });
  }
  // dW = dY^T X and db = colsum(dY): a reduction over M, done in fixed chunks whose partial
  // results are added in order, so the result does not depend on the thread count. Chunks of
  // 256 rows keep two threads within a chunk of each other (2,048-row chunks split 3,200 rows
  // 64:36); the extra partial sums are N x K each, small beside the chunk's GEMM.
  const int64_t chunk = 256, chunks = (M + chunk - 1) / chunk;
  std::vector<RowMatrix> partial_w(static_cast<size_t>(chunks));
  std::vector<Eigen::RowVectorXf> partial_b(static_cast<size_t>(has_bias ? chunks : 0));
  parallel_for(chunks, true, [&](int64_t c) {
    const int64_t r0 = c * chunk, rows = std::min(chunk, M - r0);
    ConstMapMatrix G(pg + r0 * N, rows, N);
    RowMatrix& pw = partial_w[static_cast<size_t>(c)];
    if (bf16) {  // both operands packed in pairs of rows
      pw.resize(N, K);
      gemm_bf16_packed(pack_bf16_pairs(pg + r0 * N, rows, N, N, 1), pack_bf16_pairs(px + r0 * K, rows, K, K, 1),
                       pw.data(), K, false);
    } else {
      pw.noalias() = G.transpose() * ConstMapMatrix(px + r0 * K, rows, K);
    }
    if (has_bias) partial_b[static_cast<size_t>(c)] = G.colwise().sum();
  });
  g.dweight = Tensor::zeros(weight.shape());
  MutMapMatrix dW(g.dweight.data(), N, K);
  for (const auto& p : partial_w) dW += p;
  if (has_bias) {
    g.dbias = Tensor::zeros({N});
    Eigen::Map<Eigen::RowVectorXf> db(g.dbias.data(), N);
    for (const auto& p : partial_b) db += p;
  }
  return g;
}

// ---- LayerNorm.

namespace {

#if defined(__AVX512F__)
// out[l] lane r = in[r] lane l: a 16 x 16 transpose in four shuffle stages.
inline void transpose16(const __m512 (&in)[16], __m512 (&out)[16]) {
  __m512 a[16], b[16];
  for (int i = 0; i < 8; ++i) {
    a[2 * i] = _mm512_unpacklo_ps(in[2 * i], in[2 * i + 1]);
    a[2 * i + 1] = _mm512_unpackhi_ps(in[2 * i], in[2 * i + 1]);
  }
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 2; ++j) {
      const __m512d x = _mm512_castps_pd(a[4 * i + j]), y = _mm512_castps_pd(a[4 * i + j + 2]);
      b[4 * i + j] = _mm512_castpd_ps(_mm512_unpacklo_pd(x, y));
      b[4 * i + j + 2] = _mm512_castpd_ps(_mm512_unpackhi_pd(x, y));
    }
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 4; ++j) {
      a[8 * i + j] = _mm512_shuffle_f32x4(b[8 * i + j], b[8 * i + j + 4], _MM_SHUFFLE(2, 0, 2, 0));
      a[8 * i + j + 4] = _mm512_shuffle_f32x4(b[8 * i + j], b[8 * i + j + 4], _MM_SHUFFLE(3, 1, 3, 1));
    }
  for (int j = 0; j < 8; ++j) {
    b[j] = _mm512_shuffle_f32x4(a[j], a[j + 8], _MM_SHUFFLE(2, 0, 2, 0));
    b[j + 8] = _mm512_shuffle_f32x4(a[j], a[j + 8], _MM_SHUFFLE(3, 1, 3, 1));
  }
  // b[l] is column kOrder[l]: the 64-bit unpacks leave columns 1 and 2 of each four swapped.
  static constexpr int kOrder[16] = {0, 2, 1, 3, 4, 6, 5, 7, 8, 10, 9, 11, 12, 14, 13, 15};
  for (int l = 0; l < 16; ++l) out[kOrder[l]] = b[l];
}

// Lane r = ((0 + v[r][0]) + v[r][1]) + ... + v[r][15]: each row's lanes summed left to right,
// the order the per-row loop's vectorised reduction uses, for 16 rows at once.
inline __m512 sum_lanes_in_order(const __m512 (&v)[16]) {
  __m512 t[16];
  transpose16(v, t);
  __m512 s = _mm512_setzero_ps();
  for (int l = 0; l < 16; ++l) s = _mm512_add_ps(s, t[l]);
  return s;
}

// LayerNorm of n <= 16 rows of D = 16 * C floats in one fixed order: each row's lane partial
// sums over its vectors, then its 16 lanes added left to right (the mean, then the variance
// from x - mean with FMAs); y = (x - mean) * rstd * gamma + beta. That is the order in which GCC
// vectorises the per-row loop below with AVX-512 at -O2 and above, so this gives the same bits
// as that loop did before these functions existed; written out, it gives them at every
// optimisation level. The per-row loop is bound by those reductions' serial scalar adds; here the
// lane partials of 16 rows are transposed, so the same additions run as 16 vector adds.
template <int C>
void layer_norm_rows(const float* x, const float* gamma, const float* beta, float eps, float* y, float* mean,
                     float* rstd, int n) {
  constexpr int D = 16 * C;
  __m512 part[16];
  for (int r = 0; r < 16; ++r) {
    __m512 a = _mm512_setzero_ps();
    if (r < n)
      for (int c = 0; c < C; ++c) a = _mm512_add_ps(a, _mm512_loadu_ps(x + r * D + 16 * c));
    part[r] = a;
  }
  const __m512 count = _mm512_set1_ps(static_cast<float>(D));
  const __m512 m = _mm512_div_ps(sum_lanes_in_order(part), count);
  alignas(64) float ms[16];
  _mm512_store_ps(ms, m);
  for (int r = 0; r < 16; ++r) {
    __m512 a = _mm512_setzero_ps();
    if (r < n) {
      const __m512 mr = _mm512_set1_ps(ms[r]);
      for (int c = 0; c < C; ++c) {
        const __m512 d = _mm512_sub_ps(_mm512_loadu_ps(x + r * D + 16 * c), mr);
        a = _mm512_fmadd_ps(d, d, a);
      }
    }
    part[r] = a;
  }
  const __m512 var = _mm512_add_ps(_mm512_div_ps(sum_lanes_in_order(part), count), _mm512_set1_ps(eps));
  const __m512 rs = _mm512_div_ps(_mm512_set1_ps(1.0f), _mm512_sqrt_ps(var));
  alignas(64) float rss[16];
  _mm512_store_ps(rss, rs);
  const __mmask16 valid = static_cast<__mmask16>((1u << n) - 1u);
  _mm512_mask_storeu_ps(mean, valid, m);
  _mm512_mask_storeu_ps(rstd, valid, rs);
  for (int r = 0; r < n; ++r) {
    const __m512 mr = _mm512_set1_ps(ms[r]), sr = _mm512_set1_ps(rss[r]);
    for (int c = 0; c < C; ++c) {
      const __m512 d = _mm512_sub_ps(_mm512_loadu_ps(x + r * D + 16 * c), mr);
      _mm512_storeu_ps(y + r * D + 16 * c, _mm512_fmadd_ps(_mm512_mul_ps(d, sr), _mm512_loadu_ps(gamma + 16 * c),
                                                           _mm512_loadu_ps(beta + 16 * c)));
    }
  }
}

// The backward of n <= 16 rows in the per-row loop's order, likewise: gg = dy * gamma, s1 += gg,
// s2 += xhat * gg and the dgamma / dbeta partials with FMAs, row after row; the two means' lanes
// in order; dx = rstd * (dy * gamma - s1 - xhat * s2) with two FMAs.
template <int C>
void layer_norm_backward_rows(const float* x, const float* gamma, const float* mean, const float* rstd,
                              const float* dy, float* dx, float* dgamma_partial, float* dbeta_partial, int n) {
  constexpr int D = 16 * C;
  __m512 part1[16], part2[16];
  __m512 pdg[C], pdb[C], g[C];
  for (int c = 0; c < C; ++c) {
    pdg[c] = _mm512_loadu_ps(dgamma_partial + 16 * c);
    pdb[c] = _mm512_loadu_ps(dbeta_partial + 16 * c);
    g[c] = _mm512_loadu_ps(gamma + 16 * c);
  }
  for (int r = 0; r < 16; ++r) {
    __m512 a1 = _mm512_setzero_ps(), a2 = _mm512_setzero_ps();
    if (r < n) {
      const __m512 m = _mm512_set1_ps(mean[r]), rs = _mm512_set1_ps(rstd[r]);
      for (int c = 0; c < C; ++c) {
        const __m512 gr = _mm512_loadu_ps(dy + r * D + 16 * c);
        const __m512 xhat = _mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(x + r * D + 16 * c), m), rs);
        const __m512 gg = _mm512_mul_ps(gr, g[c]);
        a1 = _mm512_add_ps(a1, gg);
        a2 = _mm512_fmadd_ps(xhat, gg, a2);
        pdg[c] = _mm512_fmadd_ps(xhat, gr, pdg[c]);
        pdb[c] = _mm512_add_ps(pdb[c], gr);
      }
    }
    part1[r] = a1;
    part2[r] = a2;
  }
  for (int c = 0; c < C; ++c) {
    _mm512_storeu_ps(dgamma_partial + 16 * c, pdg[c]);
    _mm512_storeu_ps(dbeta_partial + 16 * c, pdb[c]);
  }
  const __m512 count = _mm512_set1_ps(static_cast<float>(D));
  alignas(64) float s1[16], s2[16];
  _mm512_store_ps(s1, _mm512_div_ps(sum_lanes_in_order(part1), count));
  _mm512_store_ps(s2, _mm512_div_ps(sum_lanes_in_order(part2), count));
  for (int r = 0; r < n; ++r) {
    const __m512 m = _mm512_set1_ps(mean[r]), rs = _mm512_set1_ps(rstd[r]);
    const __m512 m1 = _mm512_set1_ps(s1[r]), m2 = _mm512_set1_ps(s2[r]);
    for (int c = 0; c < C; ++c) {
      const __m512 gr = _mm512_loadu_ps(dy + r * D + 16 * c);
      const __m512 xhat = _mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(x + r * D + 16 * c), m), rs);
      const __m512 t = _mm512_fnmadd_ps(xhat, m2, _mm512_fmsub_ps(gr, g[c], m1));
      _mm512_storeu_ps(dx + r * D + 16 * c, _mm512_mul_ps(rs, t));
    }
  }
}

// The two kernels of one width (d = 16, 32, 64 or 128); both null for any other d, which takes
// the per-row loops.
struct LayerNormKernels {
  void (*forward)(const float*, const float*, const float*, float, float*, float*, float*, int) = nullptr;
  void (*backward)(const float*, const float*, const float*, const float*, const float*, float*, float*, float*,
                   int) = nullptr;
};
template <int C>
constexpr LayerNormKernels layer_norm_kernels_of() {
  return {layer_norm_rows<C>, layer_norm_backward_rows<C>};
}
LayerNormKernels layer_norm_kernels_for(int64_t D) {
  switch (D) {
    case 16: return layer_norm_kernels_of<1>();
    case 32: return layer_norm_kernels_of<2>();
    case 64: return layer_norm_kernels_of<4>();
    case 128: return layer_norm_kernels_of<8>();
    default: return {};
  }
}
#endif

}  // namespace

LayerNormResult layer_norm(const Tensor& x, const Tensor& gamma, const Tensor& beta, float eps) {
  check_cpu(x, "layer_norm");
  check_cpu(gamma, "layer_norm");
  check_cpu(beta, "layer_norm");
  const int64_t D = x.dim(-1), rows = D == 0 ? 0 : x.numel() / D;
  if (gamma.numel() != D || beta.numel() != D)
    throw ShapeError("layer_norm: gamma/beta must have " + std::to_string(D) + " entries");
  Shape stat_shape(x.shape().begin(), x.shape().end() - 1);
  LayerNormResult r{Tensor::empty(x.shape()), Tensor::empty(stat_shape), Tensor::empty(stat_shape)};
  const float* px = x.data();
  const float* pgm = gamma.data();
  const float* pbt = beta.data();
  float* py = r.y.data();
  float* pm = r.mean.data();
  float* ps = r.rstd.data();
#if defined(__AVX512F__)
  if (const auto block = layer_norm_kernels_for(D).forward) {
    parallel_for((rows + 15) / 16, x.numel() > kParallelGrain, [&](int64_t b) {
      block(px + b * 16 * D, pgm, pbt, eps, py + b * 16 * D, pm + b * 16, ps + b * 16,
            static_cast<int>(std::min<int64_t>(16, rows - b * 16)));
    });
    return r;
  }
#endif
  parallel_for(rows, x.numel() > kParallelGrain, [&](int64_t i) {
    const float* xr = px + i * D;
    // omp simd: lets the compiler vectorise the reductions (a fixed order, so still deterministic).
    float m = 0.0f;
#pragma omp simd reduction(+ : m)
    for (int64_t j = 0; j < D; ++j) m += xr[j];
    m /= static_cast<float>(D);
    float v = 0.0f;
#pragma omp simd reduction(+ : v)
    for (int64_t j = 0; j < D; ++j) v += (xr[j] - m) * (xr[j] - m);
    v /= static_cast<float>(D);
    const float rs = 1.0f / std::sqrt(v + eps);
    float* yr = py + i * D;
    for (int64_t j = 0; j < D; ++j) yr[j] = (xr[j] - m) * rs * pgm[j] + pbt[j];
    pm[i] = m;
    ps[i] = rs;
  });
  return r;
}

LayerNormGrads layer_norm_backward(const Tensor& x, const Tensor& gamma, const Tensor& mean, const Tensor& rstd,
                                   const Tensor& dy) {
  for (const Tensor* t : {&x, &gamma, &mean, &rstd, &dy}) check_cpu(*t, "layer_norm_backward");
  const int64_t D = x.dim(-1), rows = D == 0 ? 0 : x.numel() / D;
  LayerNormGrads g{Tensor::empty(x.shape()), Tensor::zeros({D}), Tensor::zeros({D})};
  const float* px = x.data();
  const float* pgm = gamma.data();
  const float* pm = mean.data();
  const float* ps = rstd.data();
  const float* pg = dy.data();
  float* pdx = g.dx.data();
  const int64_t chunks = (rows + kRowChunk - 1) / kRowChunk;
  std::vector<float> partial(static_cast<size_t>(chunks * 2 * D), 0.0f);
#if defined(__AVX512F__)
  const auto block = layer_norm_kernels_for(D).backward;
#endif
  parallel_for(chunks, x.numel() > kParallelGrain, [&](int64_t c) {
    float* pdg = partial.data() + c * 2 * D;
    float* pdb = pdg + D;
    int64_t i = c * kRowChunk;
    const int64_t end = std::min(rows, (c + 1) * kRowChunk);
#if defined(__AVX512F__)
    if (block)
      for (; i < end; i += 16)
        block(px + i * D, pgm, pm + i, ps + i, pg + i * D, pdx + i * D, pdg, pdb,
              static_cast<int>(std::min<int64_t>(16, end - i)));
#endif
    for (; i < end; ++i) {
      const float* xr = px + i * D;
      const float* gr = pg + i * D;
      const float m = pm[i], rs = ps[i];
      // dx = rs * (g*gamma - mean(g*gamma) - xhat * mean(g*gamma*xhat))
      float s1 = 0.0f, s2 = 0.0f;
#pragma omp simd reduction(+ : s1, s2)
      for (int64_t j = 0; j < D; ++j) {
        const float xhat = (xr[j] - m) * rs;
        const float gg = gr[j] * pgm[j];
        s1 += gg;
        s2 += gg * xhat;
        pdg[j] += gr[j] * xhat;
        pdb[j] += gr[j];
      }
      s1 /= static_cast<float>(D);
      s2 /= static_cast<float>(D);
      float* dxr = pdx + i * D;
      for (int64_t j = 0; j < D; ++j) {
        const float xhat = (xr[j] - m) * rs;
        dxr[j] = rs * (gr[j] * pgm[j] - s1 - xhat * s2);
      }
    }
  });
  float* dgamma = g.dgamma.data();
  float* dbeta = g.dbeta.data();
  for (int64_t c = 0; c < chunks; ++c)
    for (int64_t j = 0; j < D; ++j) {
      dgamma[j] += partial[static_cast<size_t>(c * 2 * D + j)];
      dbeta[j] += partial[static_cast<size_t>(c * 2 * D + D + j)];
    }
  return g;
}

// ---- Indexing and layout.

namespace {

void check_index(const Tensor& a, int d, const std::vector<int64_t>& index, const Shape& index_shape,
                 const char* op) {
  if (index_shape.size() != a.shape().size())
    throw ShapeError(std::string(op) + ": index shape " + shape_string(index_shape) + " must have the rank of " +
                     shape_string(a.shape()));
  for (size_t i = 0; i < index_shape.size(); ++i)
    if (static_cast<int>(i) != d && index_shape[i] != a.shape()[i])
      throw ShapeError(std::string(op) + ": index shape " + shape_string(index_shape) + " differs from " +
                       shape_string(a.shape()) + " outside dimension " + std::to_string(d));
  if (static_cast<int64_t>(index.size()) != shape_numel(index_shape))
    throw ShapeError(std::string(op) + ": index holds " + std::to_string(index.size()) + " values, shape " +
                     shape_string(index_shape) + " needs " + std::to_string(shape_numel(index_shape)));
  const int64_t len = a.shape()[static_cast<size_t>(d)];
  for (int64_t v : index)
    if (v < 0 || v >= len)
      throw ShapeError(std::string(op) + ": index " + std::to_string(v) + " out of range [0, " +
                       std::to_string(len) + ")");
}

}  // namespace

Tensor gather(const Tensor& a, int dim, const std::vector<int64_t>& index, const Shape& index_shape) {
  check_cpu(a, "gather");
  const int d = normalise_dim(dim, a.ndim(), "gather");
  check_index(a, d, index, index_shape, "gather");
  const Axis src = split_axis(a.shape(), d);
  const Axis dst = split_axis(index_shape, d);
  Tensor out = Tensor::empty(index_shape);
  const float* x = a.data();
  float* y = out.data();
  for (int64_t o = 0; o < dst.outer; ++o)
    for (int64_t l = 0; l < dst.len; ++l)
      for (int64_t i = 0; i < dst.inner; ++i) {
        const int64_t at = (o * dst.len + l) * dst.inner + i;
        y[at] = x[(o * src.len + index[static_cast<size_t>(at)]) * src.inner + i];
      }
  return out;
}

Tensor scatter_add(const Shape& shape, int dim, const std::vector<int64_t>& index, const Tensor& src) {
  check_cpu(src, "scatter_add");
  Tensor out = Tensor::zeros(shape);
  const int d = normalise_dim(dim, out.ndim(), "scatter_add");
  check_index(out, d, index, src.shape(), "scatter_add");
  const Axis dst = split_axis(shape, d);
  const Axis from = split_axis(src.shape(), d);
  const float* x = src.data();
  float* y = out.data();
  for (int64_t o = 0; o < from.outer; ++o)
    for (int64_t l = 0; l < from.len; ++l)
      for (int64_t i = 0; i < from.inner; ++i) {
        const int64_t at = (o * from.len + l) * from.inner + i;
        y[(o * dst.len + index[static_cast<size_t>(at)]) * dst.inner + i] += x[at];
      }
  return out;
}

Tensor transpose(const Tensor& a, int dim0, int dim1) {
  check_cpu(a, "transpose");
  int d0 = normalise_dim(dim0, a.ndim(), "transpose"), d1 = normalise_dim(dim1, a.ndim(), "transpose");
  if (d0 == d1) return a.clone();
  if (d0 > d1) std::swap(d0, d1);
  // View as [A, n0, B, n1, C] and swap n0 and n1.
  const Shape& s = a.shape();
  int64_t A = 1, Bm = 1, C = 1;
  for (int i = 0; i < d0; ++i) A *= s[static_cast<size_t>(i)];
  for (int i = d0 + 1; i < d1; ++i) Bm *= s[static_cast<size_t>(i)];
  for (int i = d1 + 1; i < a.ndim(); ++i) C *= s[static_cast<size_t>(i)];
  const int64_t n0 = s[static_cast<size_t>(d0)], n1 = s[static_cast<size_t>(d1)];
  Shape out_shape = s;
  std::swap(out_shape[static_cast<size_t>(d0)], out_shape[static_cast<size_t>(d1)]);
  Tensor out = Tensor::empty(out_shape);
  const float* x = a.data();
  float* y = out.data();
  parallel_for(A * n1, a.numel() > kParallelGrain, [&](int64_t at) {
    const int64_t ia = at / n1, i1 = at - ia * n1;
    for (int64_t ib = 0; ib < Bm; ++ib)
      for (int64_t i0 = 0; i0 < n0; ++i0) {
        const float* src = x + (((ia * n0 + i0) * Bm + ib) * n1 + i1) * C;
        float* dst = y + (((ia * n1 + i1) * Bm + ib) * n0 + i0) * C;
        std::memcpy(dst, src, static_cast<size_t>(C) * sizeof(float));
      }
  });
  return out;
}

Tensor slice(const Tensor& a, int dim, int64_t begin, int64_t end) {
  check_cpu(a, "slice");
  const int d = normalise_dim(dim, a.ndim(), "slice");
  const Axis ax = split_axis(a.shape(), d);
  // Negative ends count from the end of the dimension, as Python's a[-3:-1].
  const int64_t given_begin = begin, given_end = end;
  if (begin < 0) begin += ax.len;
  if (end < 0) end += ax.len;
  if (begin < 0 || end < begin || end > ax.len)
    throw ShapeError("slice: range [" + std::to_string(given_begin) + ", " + std::to_string(given_end) +
                     ") out of range for dimension " + std::to_string(dim) + " of " + shape_string(a.shape()));
  Shape out_shape = a.shape();
  out_shape[static_cast<size_t>(d)] = end - begin;
  Tensor out = Tensor::empty(out_shape);
  const int64_t w = (end - begin) * ax.inner;
  for (int64_t o = 0; o < ax.outer; ++o)
    std::memcpy(out.data() + o * w, a.data() + (o * ax.len + begin) * ax.inner, static_cast<size_t>(w) * sizeof(float));
  return out;
}

Tensor concat(const std::vector<Tensor>& parts, int dim) {
  if (parts.empty()) throw ShapeError("concat: no tensors");
  const int d = normalise_dim(dim, parts[0].ndim(), "concat");
  Shape out_shape = parts[0].shape();
  int64_t total = 0;
  for (const Tensor& p : parts) {
    check_cpu(p, "concat");
    Shape s = p.shape();
    if (s.size() != out_shape.size()) throw ShapeError("concat: rank mismatch");
    s[static_cast<size_t>(d)] = out_shape[static_cast<size_t>(d)];
    if (s != out_shape)
      throw ShapeError("concat: shapes " + shape_string(parts[0].shape()) + " and " + shape_string(p.shape()) +
                       " differ outside dimension " + std::to_string(dim));
    total += p.shape()[static_cast<size_t>(d)];
  }
  out_shape[static_cast<size_t>(d)] = total;
  Tensor out = Tensor::empty(out_shape);
  int64_t at = 0;
  for (const Tensor& p : parts) {
    copy_into_slice(out, d, at, p);
    at += p.shape()[static_cast<size_t>(d)];
  }
  return out;
}

void copy_into_slice(Tensor& dst, int dim, int64_t begin, const Tensor& src) {
  check_cpu(dst, "copy_into_slice");
  check_cpu(src, "copy_into_slice");
  const int d = normalise_dim(dim, dst.ndim(), "copy_into_slice");
  const Axis big = split_axis(dst.shape(), d);
  const Axis small = split_axis(src.shape(), d);
  if (small.outer != big.outer || small.inner != big.inner || begin < 0 || begin + small.len > big.len)
    throw ShapeError("copy_into_slice: " + shape_string(src.shape()) + " does not fit into " +
                     shape_string(dst.shape()) + " at " + std::to_string(begin));
  const int64_t w = small.len * small.inner;
  for (int64_t o = 0; o < big.outer; ++o)
    std::memcpy(dst.data() + (o * big.len + begin) * big.inner, src.data() + o * w,
                static_cast<size_t>(w) * sizeof(float));
}

bool allclose(const Tensor& a, const Tensor& b, float rtol, float atol) {
  check_cpu(a, "allclose");
  check_cpu(b, "allclose");
  if (a.shape() != b.shape()) return false;
  const float* x = a.data();
  const float* y = b.data();
  for (int64_t i = 0; i < a.numel(); ++i) {
    if (std::isnan(x[i]) || std::isnan(y[i])) return false;
    if (x[i] == y[i]) continue;  // equal infinities
    if (std::fabs(x[i] - y[i]) > atol + rtol * std::fabs(y[i])) return false;
  }
  return true;
}

float max_abs_diff(const Tensor& a, const Tensor& b) {
  check_cpu(a, "max_abs_diff");
  check_cpu(b, "max_abs_diff");
  if (a.shape() != b.shape())
    throw ShapeError("max_abs_diff: shapes " + shape_string(a.shape()) + " and " + shape_string(b.shape()));
  float m = 0.0f;
  for (int64_t i = 0; i < a.numel(); ++i) m = std::max(m, std::fabs(a.data()[i] - b.data()[i]));
  return m;
}

}  // namespace grevit::tensor::GREVIT_ISA_NS
