// matmul, linear, linear_backward and layer_norm against naive loops (double precision where it
// matters), and the thread-count independence of the reductions.
#include <gtest/gtest.h>
#include <omp.h>

#include <Eigen/Core>
#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "tensor/ops.h"
#include "tensor/random.h"

namespace {

namespace T = grevit::tensor;
using T::Rng;
using T::Shape;
using T::ShapeError;
using T::Tensor;

// Element (r, c) of op(X) where X is a row-major [rows, cols] matrix starting at p.
float at_op(const float* p, int64_t cols, bool trans, int64_t r, int64_t c) {
  return trans ? p[c * cols + r] : p[r * cols + c];
}

// Naive C = op(A) op(B) per batch; b_batch = 0 means B is shared.
Tensor naive_matmul(const Tensor& a, const Tensor& b, bool ta, bool tb) {
  const bool batched = a.ndim() == 3;
  const int64_t B = batched ? a.dim(0) : 1;
  const int64_t ar = a.dim(-2), ac = a.dim(-1), br = b.dim(-2), bc = b.dim(-1);
  const int64_t M = ta ? ac : ar, K = ta ? ar : ac, N = tb ? br : bc;
  Tensor out = batched ? Tensor::empty({B, M, N}) : Tensor::empty({M, N});
  for (int64_t i = 0; i < B; ++i) {
    const float* pa = a.data() + i * ar * ac;
    const float* pb = b.data() + (b.ndim() == 3 ? i * br * bc : 0);
    for (int64_t m = 0; m < M; ++m)
      for (int64_t n = 0; n < N; ++n) {
        double s = 0;
        for (int64_t k = 0; k < K; ++k)
          s += static_cast<double>(at_op(pa, ac, ta, m, k)) * at_op(pb, bc, tb, k, n);
        out.data()[(i * M + m) * N + n] = static_cast<float>(s);
      }
  }
  return out;
}

Tensor naive_linear(const Tensor& x, const Tensor& w, const Tensor& b) {
  const int64_t K = w.dim(1), N = w.dim(0), M = x.numel() / K;
  Shape s = x.shape();
  s.back() = N;
  Tensor out = Tensor::empty(s);
  for (int64_t m = 0; m < M; ++m)
    for (int64_t n = 0; n < N; ++n) {
      double acc = b.defined() ? b.data()[n] : 0.0;
      for (int64_t k = 0; k < K; ++k) acc += static_cast<double>(x.data()[m * K + k]) * w.data()[n * K + k];
      out.data()[m * N + n] = static_cast<float>(acc);
    }
  return out;
}

void expect_close(const Tensor& got, const Tensor& want, float tol, const std::string& what) {
  ASSERT_EQ(got.shape(), want.shape()) << what;
  EXPECT_LE(T::max_abs_diff(got, want), tol) << what;
}

TEST(Matmul, TwoDHandComputed) {
  const Tensor a = Tensor::from_vector({2, 3}, {1, 2, 3, 4, 5, 6});
  const Tensor b = Tensor::from_vector({3, 2}, {7, 8, 9, 10, 11, 12});
  Tensor c = T::matmul(a, b);
  EXPECT_EQ(c.shape(), (Shape{2, 2}));
  EXPECT_EQ(c.to_vector(), (std::vector<float>{58, 64, 139, 154}));
  // a^T b^T = (b a)^T: [3,2] result.
  Tensor d = T::matmul(a, b, true, true);
  EXPECT_EQ(d.shape(), (Shape{3, 3}));
  EXPECT_EQ(d.to_vector(), (std::vector<float>{39, 49, 59, 54, 68, 82, 69, 87, 105}));
}

TEST(Matmul, AllTransposeCombinationsMatchNaive) {
  Rng rng(11);
  const int64_t M = 5, K = 7, N = 4, B = 3;
  for (int ta = 0; ta < 2; ++ta)
    for (int tb = 0; tb < 2; ++tb) {
      const std::string tag = "ta=" + std::to_string(ta) + " tb=" + std::to_string(tb);
      const Shape sa = ta ? Shape{K, M} : Shape{M, K};
      const Shape sb = tb ? Shape{N, K} : Shape{K, N};
      // 2-D.
      const Tensor a = T::randn(sa, rng), b = T::randn(sb, rng);
      Tensor c = T::matmul(a, b, ta, tb);
      EXPECT_EQ(c.shape(), (Shape{M, N})) << tag;
      expect_close(c, naive_matmul(a, b, ta, tb), 1e-5f, "2-D " + tag);
      // Batched 3-D x 3-D.
      const Tensor a3 = T::randn({B, sa[0], sa[1]}, rng), b3 = T::randn({B, sb[0], sb[1]}, rng);
      Tensor c3 = T::matmul(a3, b3, ta, tb);
      EXPECT_EQ(c3.shape(), (Shape{B, M, N})) << tag;
      expect_close(c3, naive_matmul(a3, b3, ta, tb), 1e-5f, "batched " + tag);
      // 3-D x shared 2-D.
      Tensor c32 = T::matmul(a3, b, ta, tb);
      EXPECT_EQ(c32.shape(), (Shape{B, M, N})) << tag;
      expect_close(c32, naive_matmul(a3, b, ta, tb), 1e-5f, "3-D x 2-D " + tag);
    }
}

TEST(Matmul, LargeBatchesAndLargeMatrices) {
  Rng rng(12);
  // Many small products (one per thread) and a few larger ones (Eigen-threaded).
  const Tensor a = T::randn({33, 4, 6}, rng), b = T::randn({33, 6, 5}, rng);
  expect_close(T::matmul(a, b), naive_matmul(a, b, false, false), 1e-5f, "many small");
  const Tensor c = T::randn({2, 300, 64}, rng), d = T::randn({2, 300, 64}, rng);
  expect_close(T::matmul(c, d, false, true), naive_matmul(c, d, false, true), 1e-4f, "few large");
}

TEST(Matmul, ShapeErrorsNameTheShapes) {
  try {
    T::matmul(Tensor::zeros({2, 3}), Tensor::zeros({4, 5}));
    FAIL() << "expected ShapeError";
  } catch (const ShapeError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("[2, 3]"), std::string::npos) << m;
    EXPECT_NE(m.find("[4, 5]"), std::string::npos) << m;
  }
  EXPECT_THROW(T::matmul(Tensor::zeros({2, 3}), Tensor::zeros({2, 3}), false, false), ShapeError);
  EXPECT_NO_THROW(T::matmul(Tensor::zeros({2, 3}), Tensor::zeros({2, 3}), false, true));
  EXPECT_THROW(T::matmul(Tensor::zeros({2, 2, 3}), Tensor::zeros({3, 3, 2})), ShapeError);  // batch mismatch
  EXPECT_THROW(T::matmul(Tensor::zeros({3}), Tensor::zeros({3, 2})), ShapeError);
  EXPECT_THROW(T::matmul(Tensor::zeros({3, 2}), Tensor::zeros({2, 3, 2})), ShapeError);  // 2-D x 3-D
}

TEST(Linear, MatchesNaiveWithAndWithoutBias) {
  Rng rng(13);
  const Tensor w = T::randn({6, 5}, rng), b = T::randn({6}, rng);
  // Few rows, a 3-D input, and many rows crossing the 256-row blocks (with a ragged last block).
  for (const Shape& xs : {Shape{3, 5}, Shape{2, 4, 5}, Shape{700, 5}, Shape{5}}) {
    const Tensor x = T::randn(xs, rng);
    Tensor y = T::linear(x, w, b);
    Shape want = xs;
    want.back() = 6;
    EXPECT_EQ(y.shape(), want);
    expect_close(y, naive_linear(x, w, b), 1e-5f, "bias " + T::shape_string(xs));
    expect_close(T::linear(x, w, Tensor()), naive_linear(x, w, Tensor()), 1e-5f, "no bias " + T::shape_string(xs));
  }
  // Eigen directly, for a hand check of the orientation: y = x W^T + b.
  const Tensor x = T::randn({4, 5}, rng);
  Eigen::Map<const Eigen::Matrix<float, 4, 5, Eigen::RowMajor>> X(x.data());
  Eigen::Map<const Eigen::Matrix<float, 6, 5, Eigen::RowMajor>> W(w.data());
  Eigen::Map<const Eigen::Matrix<float, 1, 6>> Bv(b.data());
  Eigen::Matrix<float, 4, 6, Eigen::RowMajor> Y = X * W.transpose();
  Y.rowwise() += Bv;
  Tensor y = T::linear(x, w, b);
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 6; ++j) EXPECT_NEAR(y.data()[i * 6 + j], Y(i, j), 1e-5f);
}

TEST(Linear, AResidualIsAddedToTheOutput) {
  Rng rng(17);
  const Tensor w = T::randn({6, 5}, rng), b = T::randn({6}, rng);
  for (const Shape& xs : {Shape{3, 5}, Shape{2, 4, 5}, Shape{700, 5}}) {
    const Tensor x = T::randn(xs, rng);
    Shape ys = xs;
    ys.back() = 6;
    const Tensor r = T::randn(ys, rng);
    expect_close(T::linear(x, w, b, r), T::add(naive_linear(x, w, b), r), 1e-5f, "bias " + T::shape_string(xs));
    expect_close(T::linear(x, w, Tensor(), r), T::add(naive_linear(x, w, Tensor()), r), 1e-5f,
                 "no bias " + T::shape_string(xs));
  }
  EXPECT_THROW(T::linear(Tensor::zeros({2, 5}), w, b, Tensor::zeros({2, 5})), ShapeError);  // not the output's shape
}

TEST(Linear, ResultsAreTheSameOnAnyThreadCount) {
  // The row blocks are shared out by the thread count; a row's arithmetic must not depend on
  // them (nor the chunked weight-gradient reduction on the threads), bit for bit.
  Rng rng(23);
  const int saved = omp_get_max_threads();
  for (const int64_t M : {777, 3200}) {
    const Tensor x = T::randn({M, 64}, rng), w = T::randn({192, 64}, rng), b = T::randn({192}, rng),
                 r = T::randn({M, 192}, rng), g = T::randn({M, 192}, rng);
    omp_set_num_threads(1);
    const Tensor y1 = T::linear(x, w, b, r);
    const T::LinearGrads g1 = T::linear_backward(x, w, g, true, true);
    omp_set_num_threads(3);
    const Tensor y3 = T::linear(x, w, b, r);
    const T::LinearGrads g3 = T::linear_backward(x, w, g, true, true);
    EXPECT_EQ(y1.to_vector(), y3.to_vector()) << M;
    EXPECT_EQ(g1.dx.to_vector(), g3.dx.to_vector()) << M;
    EXPECT_EQ(g1.dweight.to_vector(), g3.dweight.to_vector()) << M;
    EXPECT_EQ(g1.dbias.to_vector(), g3.dbias.to_vector()) << M;
  }
  omp_set_num_threads(saved);
}

TEST(Linear, ShapeErrors) {
  EXPECT_THROW(T::linear(Tensor::zeros({2, 4}), Tensor::zeros({3, 5}), Tensor()), ShapeError);
  EXPECT_THROW(T::linear(Tensor::zeros({2, 5}), Tensor::zeros({3, 5}), Tensor::zeros({4})), ShapeError);
  EXPECT_THROW(T::linear(Tensor::zeros({2, 5}), Tensor::zeros({15}), Tensor()), ShapeError);
  try {
    T::linear(Tensor::zeros({2, 4}), Tensor::zeros({3, 5}), Tensor());
  } catch (const ShapeError& e) {
    EXPECT_NE(std::string(e.what()).find("[2, 4]"), std::string::npos) << e.what();
  }
  EXPECT_THROW(T::linear_backward(Tensor::zeros({2, 5}), Tensor::zeros({3, 5}), Tensor::zeros({2, 4}), true, true),
               ShapeError);
}

TEST(Linear, BackwardMatchesNaive) {
  Rng rng(14);
  const int64_t K = 5, N = 3;
  const Tensor w = T::randn({N, K}, rng);
  for (int64_t M : {int64_t{4}, int64_t{600}, int64_t{4500}}) {
    const Tensor x = T::randn({M, K}, rng), dy = T::randn({M, N}, rng);
    T::LinearGrads g = T::linear_backward(x, w, dy, true, true);
    Tensor dx = Tensor::empty({M, K}), dw = Tensor::empty({N, K}), db = Tensor::empty({N});
    for (int64_t m = 0; m < M; ++m)
      for (int64_t k = 0; k < K; ++k) {
        double s = 0;
        for (int64_t n = 0; n < N; ++n) s += static_cast<double>(dy.data()[m * N + n]) * w.data()[n * K + k];
        dx.data()[m * K + k] = static_cast<float>(s);
      }
    for (int64_t n = 0; n < N; ++n) {
      double sb = 0;
      for (int64_t k = 0; k < K; ++k) {
        double s = 0;
        for (int64_t m = 0; m < M; ++m) s += static_cast<double>(dy.data()[m * N + n]) * x.data()[m * K + k];
        dw.data()[n * K + k] = static_cast<float>(s);
      }
      for (int64_t m = 0; m < M; ++m) sb += dy.data()[m * N + n];
      db.data()[n] = static_cast<float>(sb);
    }
    const float tol = 1e-5f * static_cast<float>(M);
    expect_close(g.dx, dx, 1e-5f, "dx M=" + std::to_string(M));
    expect_close(g.dweight, dw, tol, "dW M=" + std::to_string(M));
    expect_close(g.dbias, db, tol, "db M=" + std::to_string(M));
    // Without dx or bias those outputs are skipped, the rest is unchanged.
    T::LinearGrads h = T::linear_backward(x, w, dy, false, false);
    EXPECT_FALSE(h.dx.defined());
    EXPECT_FALSE(h.dbias.defined());
    EXPECT_EQ(h.dweight.to_vector(), g.dweight.to_vector());
  }
  // A 3-D input flattens its leading dims.
  const Tensor x3 = T::randn({2, 3, K}, rng), dy3 = T::randn({2, 3, N}, rng);
  T::LinearGrads g3 = T::linear_backward(x3, w, dy3, true, true);
  T::LinearGrads g2 = T::linear_backward(x3.reshape({6, K}), w, dy3.reshape({6, N}), true, true);
  EXPECT_EQ(g3.dx.shape(), x3.shape());
  EXPECT_EQ(g3.dx.to_vector(), g2.dx.to_vector());
  EXPECT_EQ(g3.dweight.to_vector(), g2.dweight.to_vector());
}

// Reference LayerNorm in double.
struct LnRef {
  std::vector<double> y, dx, dgamma, dbeta, mean, rstd;
};
LnRef layer_norm_reference(const Tensor& x, const Tensor& gamma, const Tensor& beta, const Tensor& dy, double eps) {
  const int64_t D = x.dim(-1), R = x.numel() / D;
  LnRef r;
  r.y.resize(static_cast<size_t>(x.numel()));
  r.dx.resize(static_cast<size_t>(x.numel()));
  r.dgamma.assign(static_cast<size_t>(D), 0.0);
  r.dbeta.assign(static_cast<size_t>(D), 0.0);
  for (int64_t i = 0; i < R; ++i) {
    const float* xr = x.data() + i * D;
    const float* gr = dy.data() + i * D;
    double m = 0, v = 0;
    for (int64_t j = 0; j < D; ++j) m += xr[j];
    m /= static_cast<double>(D);
    for (int64_t j = 0; j < D; ++j) v += (xr[j] - m) * (xr[j] - m);
    v /= static_cast<double>(D);
    const double rs = 1.0 / std::sqrt(v + eps);
    r.mean.push_back(m);
    r.rstd.push_back(rs);
    std::vector<double> xhat(static_cast<size_t>(D));
    double s1 = 0, s2 = 0;
    for (int64_t j = 0; j < D; ++j) {
      const auto ju = static_cast<size_t>(j);
      xhat[ju] = (xr[j] - m) * rs;
      r.y[static_cast<size_t>(i * D + j)] = xhat[ju] * gamma.data()[j] + beta.data()[j];
      const double gg = static_cast<double>(gr[j]) * gamma.data()[j];
      s1 += gg;
      s2 += gg * xhat[ju];
      r.dgamma[ju] += gr[j] * xhat[ju];
      r.dbeta[ju] += gr[j];
    }
    s1 /= static_cast<double>(D);
    s2 /= static_cast<double>(D);
    for (int64_t j = 0; j < D; ++j) {
      const auto ju = static_cast<size_t>(j);
      r.dx[static_cast<size_t>(i * D + j)] = rs * (static_cast<double>(gr[j]) * gamma.data()[j] - s1 - xhat[ju] * s2);
    }
  }
  return r;
}

void expect_near_vec(const Tensor& got, const std::vector<double>& want, double tol, const char* what) {
  ASSERT_EQ(got.numel(), static_cast<int64_t>(want.size())) << what;
  double worst = 0;
  for (int64_t i = 0; i < got.numel(); ++i)
    worst = std::max(worst, std::fabs(got.data()[i] - want[static_cast<size_t>(i)]));
  EXPECT_LE(worst, tol) << what;
}

TEST(LayerNorm, ForwardAndBackwardMatchDoubleReference) {
  Rng rng(15);
  // D = 16, 32, 64 and 128 with 16 or more rows take the 16-row AVX-512 path where the CPU has it.
  for (const Shape& xs : {Shape{3, 8}, Shape{2, 5, 7}, Shape{600, 6}, Shape{37, 64}, Shape{4, 5, 32}, Shape{16, 16},
                          Shape{33, 128}}) {
    const int64_t D = xs.back();
    const Tensor x = T::add_scalar(T::randn(xs, rng, 2.0f), 3.0f);
    const Tensor gamma = T::randn({D}, rng), beta = T::randn({D}, rng), dy = T::randn(xs, rng);
    T::LayerNormResult r = T::layer_norm(x, gamma, beta, 1e-5f);
    Shape stat(xs.begin(), xs.end() - 1);
    EXPECT_EQ(r.mean.shape(), stat);
    EXPECT_EQ(r.rstd.shape(), stat);
    const LnRef ref = layer_norm_reference(x, gamma, beta, dy, 1e-5);
    expect_near_vec(r.y, ref.y, 1e-4, "y");
    expect_near_vec(r.mean, ref.mean, 1e-5, "mean");
    expect_near_vec(r.rstd, ref.rstd, 1e-4, "rstd");
    T::LayerNormGrads g = T::layer_norm_backward(x, gamma, r.mean, r.rstd, dy);
    EXPECT_EQ(g.dx.shape(), x.shape());
    EXPECT_EQ(g.dgamma.shape(), (Shape{D}));
    expect_near_vec(g.dx, ref.dx, 1e-4, "dx");
    const double tol = 1e-5 * static_cast<double>(x.numel() / D);
    expect_near_vec(g.dgamma, ref.dgamma, tol, "dgamma");
    expect_near_vec(g.dbeta, ref.dbeta, tol, "dbeta");
  }
}

// A row's LayerNorm does not depend on the rows around it: a model's forward pass gives the same
// bits whatever the batch. Row counts that are and are not multiples of 16 (the AVX-512 build
// normalises 16 rows at a time).
TEST(LayerNorm, EachRowIsNormalisedAloneBitForBit) {
  Rng rng(16);
  for (const int64_t D : {16, 32, 64, 128, 24}) {
    const int64_t R = 35;
    // Mixed scales and offsets, so that rounding differs from row to row.
    Tensor x = T::randn({R, D}, rng);
    for (int64_t i = 0; i < R; ++i)
      for (int64_t j = 0; j < D; ++j) {
        float& e = x.data()[i * D + j];
        e = e * std::pow(10.0f, static_cast<float>(i % 5) - 2.0f) + static_cast<float>(i % 7) * 0.37f;
      }
    const Tensor gamma = T::randn({D}, rng), beta = T::randn({D}, rng), dy = T::randn({R, D}, rng);
    const T::LayerNormResult all = T::layer_norm(x, gamma, beta, 1e-5f);
    const T::LayerNormGrads grads = T::layer_norm_backward(x, gamma, all.mean, all.rstd, dy);
    for (int64_t i = 0; i < R; ++i) {
      const auto row = [&](const Tensor& t) {
        return Tensor::from_vector({1, D}, std::vector<float>(t.data() + i * D, t.data() + (i + 1) * D));
      };
      const T::LayerNormResult one = T::layer_norm(row(x), gamma, beta, 1e-5f);
      ASSERT_EQ(std::memcmp(one.y.data(), all.y.data() + i * D, static_cast<size_t>(D) * sizeof(float)), 0)
          << "D " << D << " row " << i;
      ASSERT_EQ(std::memcmp(one.mean.data(), all.mean.data() + i, sizeof(float)), 0) << "D " << D << " row " << i;
      ASSERT_EQ(std::memcmp(one.rstd.data(), all.rstd.data() + i, sizeof(float)), 0) << "D " << D << " row " << i;
      const T::LayerNormGrads g = T::layer_norm_backward(row(x), gamma, one.mean, one.rstd, row(dy));
      ASSERT_EQ(std::memcmp(g.dx.data(), grads.dx.data() + i * D, static_cast<size_t>(D) * sizeof(float)), 0)
          << "D " << D << " row " << i;
    }
  }
}

TEST(LayerNorm, NormalisesAndChecksShapes) {
  // gamma = 1, beta = 0: each row has mean 0 and variance ~1.
  const Tensor x = Tensor::from_vector({2, 4}, {1, 2, 3, 4, -10, 0, 10, 20});
  T::LayerNormResult r = T::layer_norm(x, Tensor::ones({4}), Tensor::zeros({4}), 0.0f);
  // Row 0: mean 2.5, var 1.25.
  const float s = 1.0f / std::sqrt(1.25f);
  EXPECT_NEAR(r.y.data()[0], -1.5f * s, 1e-5f);
  EXPECT_NEAR(r.y.data()[3], 1.5f * s, 1e-5f);
  EXPECT_NEAR(r.mean.data()[1], 5.0f, 1e-6f);
  for (int row = 0; row < 2; ++row) {
    double m = 0, v = 0;
    for (int j = 0; j < 4; ++j) m += r.y.data()[row * 4 + j];
    for (int j = 0; j < 4; ++j) v += r.y.data()[row * 4 + j] * r.y.data()[row * 4 + j];
    EXPECT_NEAR(m / 4, 0.0, 1e-6);
    EXPECT_NEAR(v / 4, 1.0, 1e-5);
  }
  EXPECT_THROW(T::layer_norm(x, Tensor::ones({3}), Tensor::zeros({4}), 1e-5f), ShapeError);
  EXPECT_THROW(T::layer_norm(x, Tensor::ones({4}), Tensor::zeros({5}), 1e-5f), ShapeError);
}

// Runs f with 1 and then 2 OpenMP threads and expects bit-identical outputs.
template <typename F>
void expect_thread_independent(F f, const char* what) {
  const int saved = omp_get_max_threads();
  omp_set_num_threads(1);
  const std::vector<float> one = f();
  omp_set_num_threads(2);
  const std::vector<float> two = f();
  omp_set_num_threads(saved);
  ASSERT_EQ(one.size(), two.size()) << what;
  EXPECT_EQ(std::memcmp(one.data(), two.data(), one.size() * sizeof(float)), 0) << what;
}

TEST(Determinism, ReductionsDoNotDependOnTheThreadCount) {
  Rng rng(16);
  const Tensor big = T::randn({300000}, rng);
  expect_thread_independent([&] { return T::sum_all(big).to_vector(); }, "sum_all");
  expect_thread_independent([&] { return T::mean_all(big).to_vector(); }, "mean_all");

  const Tensor x = T::randn({9000, 16}, rng), w = T::randn({8, 16}, rng), dy = T::randn({9000, 8}, rng);
  expect_thread_independent([&] { return T::linear_backward(x, w, dy, false, true).dweight.to_vector(); },
                            "linear_backward dW");
  expect_thread_independent([&] { return T::linear_backward(x, w, dy, false, true).dbias.to_vector(); },
                            "linear_backward db");
  expect_thread_independent([&] { return T::sum_to_shape(dy, {8}).to_vector(); }, "sum_to_shape");
  const Tensor g = T::randn({16}, rng), b = T::randn({16}, rng);
  T::LayerNormResult ln = T::layer_norm(x, g, b, 1e-5f);
  const Tensor dyl = T::randn({9000, 16}, rng);
  expect_thread_independent(
      [&] { return T::layer_norm_backward(x, g, ln.mean, ln.rstd, dyl).dgamma.to_vector(); }, "layer_norm dgamma");
}

}  // namespace
