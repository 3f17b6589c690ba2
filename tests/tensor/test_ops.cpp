// Elementwise ops, broadcasting, reductions, softmax and the indexing/layout ops, each against
// hand-computed values or a plain loop.
#include "tensor/ops.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include "tensor/random.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::error_message;

namespace T = grevit::tensor;
using T::Rng;
using T::Shape;
using T::ShapeError;
using T::Tensor;

constexpr float kInf = std::numeric_limits<float>::infinity();

Tensor iota(const Shape& shape, float start = 0.0f, float step = 1.0f) {
  Tensor t = Tensor::empty(shape);
  for (int64_t i = 0; i < t.numel(); ++i) t.data()[i] = start + step * static_cast<float>(i);
  return t;
}

void expect_values(const Tensor& t, const Shape& shape, const std::vector<float>& values, float tol = 1e-6f) {
  ASSERT_EQ(t.shape(), shape) << T::shape_string(t.shape()) << " vs " << T::shape_string(shape);
  ASSERT_EQ(t.numel(), static_cast<int64_t>(values.size()));
  for (int64_t i = 0; i < t.numel(); ++i)
    EXPECT_NEAR(t.data()[i], values[static_cast<size_t>(i)], tol) << "element " << i;
}

// Plain reference for broadcasting: index each input through its padded shape.
Tensor broadcast_reference(const Tensor& a, const Tensor& b, const std::function<float(float, float)>& f) {
  const Shape out = T::broadcast_shapes(a.shape(), b.shape());
  Tensor r = Tensor::empty(out);
  const size_t nd = out.size();
  auto padded = [&](const Shape& s) {
    Shape p(nd, 1);
    for (size_t i = 0; i < s.size(); ++i) p[nd - s.size() + i] = s[i];
    return p;
  };
  const Shape pa = padded(a.shape()), pb = padded(b.shape());
  std::vector<int64_t> idx(nd, 0);
  for (int64_t i = 0; i < r.numel(); ++i) {
    int64_t rem = i;
    for (size_t d = nd; d-- > 0;) {
      idx[d] = rem % out[d];
      rem /= out[d];
    }
    int64_t ia = 0, ib = 0;
    for (size_t d = 0; d < nd; ++d) {
      ia = ia * pa[d] + (pa[d] == 1 ? 0 : idx[d]);
      ib = ib * pb[d] + (pb[d] == 1 ? 0 : idx[d]);
    }
    r.data()[i] = f(a.data()[ia], b.data()[ib]);
  }
  return r;
}

// ---- Elementwise.

TEST(Elementwise, UnaryOpsMatchTheStandardLibrary) {
  const Tensor x = Tensor::from_vector({2, 3}, {-2.0f, -0.5f, 0.0f, 0.3f, 1.0f, 2.5f});
  const Tensor pos = Tensor::from_vector({4}, {0.25f, 1.0f, 2.0f, 9.0f});
  const std::vector<float> xv = x.to_vector();
  auto each = [](const std::vector<float>& v, const std::function<float(float)>& f) {
    std::vector<float> out;
    for (float e : v) out.push_back(f(e));
    return out;
  };
  expect_values(T::neg(x), {2, 3}, each(xv, [](float v) { return -v; }));
  expect_values(T::exp(x), {2, 3}, each(xv, [](float v) { return std::exp(v); }), 1e-5f);
  expect_values(T::tanh(x), {2, 3}, each(xv, [](float v) { return std::tanh(v); }));
  expect_values(T::sigmoid(x), {2, 3}, each(xv, [](float v) { return 1.0f / (1.0f + std::exp(-v)); }));
  expect_values(T::relu(x), {2, 3}, {0, 0, 0, 0.3f, 1.0f, 2.5f});
  expect_values(T::abs(x), {2, 3}, {2, 0.5f, 0, 0.3f, 1, 2.5f});
  expect_values(T::clamp(x, -1.0f, 1.0f), {2, 3}, {-1, -0.5f, 0, 0.3f, 1, 1});
  expect_values(T::add_scalar(x, 1.5f), {2, 3}, each(xv, [](float v) { return v + 1.5f; }));
  expect_values(T::mul_scalar(x, -2.0f), {2, 3}, each(xv, [](float v) { return v * -2.0f; }));
  expect_values(T::log(pos), {4}, {std::log(0.25f), 0.0f, std::log(2.0f), std::log(9.0f)});
  expect_values(T::sqrt(pos), {4}, {0.5f, 1.0f, std::sqrt(2.0f), 3.0f});
  expect_values(T::pow(pos, 2.0f), {4}, {0.0625f, 1.0f, 4.0f, 81.0f}, 1e-5f);
  expect_values(T::pow(pos, -0.5f), {4}, {2.0f, 1.0f, 1.0f / std::sqrt(2.0f), 1.0f / 3.0f});
  // gelu(x) = x * Phi(x); Phi(1) = 0.841344746, gelu(-2) = -2 * 0.022750132.
  Tensor g = T::gelu(Tensor::from_vector({3}, {-2.0f, 0.0f, 1.0f}));
  expect_values(g, {3}, {-0.045500264f, 0.0f, 0.841344746f}, 1e-6f);
}

TEST(Elementwise, ActivationBackwards) {
  const Tensor x = Tensor::from_vector({4}, {-1.0f, -0.1f, 0.2f, 3.0f});
  const Tensor g = Tensor::from_vector({4}, {1.0f, 2.0f, 3.0f, 4.0f});
  expect_values(T::relu_backward(x, g), {4}, {0, 0, 3, 4});
  // d gelu / dx = Phi(x) + x phi(x), checked against a central difference in double.
  Tensor d = T::gelu_backward(x, g);
  for (int i = 0; i < 4; ++i) {
    const double v = x.data()[i], h = 1e-5;
    auto gelu = [](double t) { return 0.5 * t * (1.0 + std::erf(t / std::sqrt(2.0))); };
    const double numeric = (gelu(v + h) - gelu(v - h)) / (2 * h);
    EXPECT_NEAR(d.data()[i], g.data()[i] * numeric, 1e-5);
  }
}

TEST(Elementwise, BinarySameShape) {
  const Tensor a = Tensor::from_vector({2, 2}, {1, 2, 3, 4});
  const Tensor b = Tensor::from_vector({2, 2}, {5, -6, 0.5f, 4});
  expect_values(T::add(a, b), {2, 2}, {6, -4, 3.5f, 8});
  expect_values(T::sub(a, b), {2, 2}, {-4, 8, 2.5f, 0});
  expect_values(T::mul(a, b), {2, 2}, {5, -12, 1.5f, 16});
  expect_values(T::div(a, b), {2, 2}, {0.2f, -1.0f / 3.0f, 6, 1});
  expect_values(T::maximum(a, b), {2, 2}, {5, 2, 3, 4});
  expect_values(T::minimum(a, b), {2, 2}, {1, -6, 0.5f, 4});
}

TEST(Elementwise, BroadcastScalar) {
  const Tensor a = Tensor::from_vector({2, 2}, {1, 2, 3, 4});
  const Tensor s = Tensor::scalar(10.0f);
  expect_values(T::sub(a, s), {2, 2}, {-9, -8, -7, -6});
  expect_values(T::sub(s, a), {2, 2}, {9, 8, 7, 6});
  expect_values(T::div(s, a), {2, 2}, {10, 5, 10.0f / 3.0f, 2.5f});
  // A one-element tensor of rank 1 broadcasts the same way; a [1,1] against a [3] widens the rank.
  expect_values(T::mul(a, Tensor::full({1}, 2.0f)), {2, 2}, {2, 4, 6, 8});
  expect_values(T::add(Tensor::full({1, 1}, 1.0f), Tensor::from_vector({3}, {1, 2, 3})), {1, 3}, {2, 3, 4});
}

TEST(Elementwise, BroadcastSuffixBias) {
  const Tensor x = iota({2, 3, 4});
  const Tensor bias = Tensor::from_vector({4}, {100, 200, 300, 400});
  Tensor y = T::add(x, bias);
  ASSERT_EQ(y.shape(), (Shape{2, 3, 4}));
  for (int64_t i = 0; i < 24; ++i) EXPECT_EQ(y.data()[i], static_cast<float>(i) + bias.data()[i % 4]);
  // Bias on the left operand of a non-commutative op.
  Tensor z = T::sub(bias, x);
  for (int64_t i = 0; i < 24; ++i) EXPECT_EQ(z.data()[i], bias.data()[i % 4] - static_cast<float>(i));
  // A [3, 4] suffix.
  const Tensor m = iota({3, 4}, 0.5f);
  EXPECT_TRUE(T::allclose(T::mul(x, m), broadcast_reference(x, m, [](float p, float q) { return p * q; })));
  EXPECT_TRUE(T::allclose(T::div(m, T::add_scalar(x, 1.0f)),
                          broadcast_reference(m, T::add_scalar(x, 1.0f), [](float p, float q) { return p / q; })));
}

TEST(Elementwise, BroadcastGeneral) {
  // [2,1,3] + [4,1] -> [2,4,3]: out[i,j,k] = a[i,0,k] + b[j,0].
  const Tensor a = iota({2, 1, 3});
  const Tensor b = iota({4, 1}, 10.0f, 10.0f);
  Tensor y = T::add(a, b);
  ASSERT_EQ(y.shape(), (Shape{2, 4, 3}));
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 4; ++j)
      for (int k = 0; k < 3; ++k)
        EXPECT_EQ(y.data()[(i * 4 + j) * 3 + k], a.data()[i * 3 + k] + b.data()[j]) << i << j << k;
  EXPECT_TRUE(T::allclose(T::sub(b, a), broadcast_reference(b, a, [](float p, float q) { return p - q; })));

  // Column broadcast [3,1] x [3,4], and [1,4] x [3,1] (both broadcast).
  Rng rng(2);
  const Tensor c = T::randn({3, 1}, rng), d = T::randn({3, 4}, rng), e = T::randn({1, 4}, rng);
  EXPECT_TRUE(T::allclose(T::mul(c, d), broadcast_reference(c, d, [](float p, float q) { return p * q; })));
  EXPECT_TRUE(T::allclose(T::mul(d, c), broadcast_reference(d, c, [](float p, float q) { return p * q; })));
  Tensor ec = T::sub(e, c);
  ASSERT_EQ(ec.shape(), (Shape{3, 4}));
  EXPECT_TRUE(T::allclose(ec, broadcast_reference(e, c, [](float p, float q) { return p - q; })));
  // Middle-dimension broadcast [2,3,4] * [2,1,4].
  const Tensor f = T::randn({2, 3, 4}, rng), g = T::randn({2, 1, 4}, rng);
  EXPECT_TRUE(T::allclose(T::maximum(f, g), broadcast_reference(f, g, [](float p, float q) { return std::max(p, q); })));
}

TEST(Elementwise, LargeInputsUseThreadsAndStayExact) {
  // Above the parallel grain: results must equal the plain loop exactly.
  Rng rng(4);
  const Tensor a = T::randn({300, 257}, rng), b = T::randn({257}, rng);
  Tensor y = T::mul(a, b);
  for (int64_t i = 0; i < a.numel(); ++i) ASSERT_EQ(y.data()[i], a.data()[i] * b.data()[i % 257]);
  Tensor e = T::exp(a);
  for (int64_t i = 0; i < a.numel(); ++i) ASSERT_EQ(e.data()[i], std::exp(a.data()[i]));
}

TEST(Elementwise, BroadcastErrorsNameTheShapes) {
  std::string m = error_message<ShapeError>([] { T::add(Tensor::zeros({2, 3}), Tensor::zeros({4})); });
  EXPECT_EQ(m.rfind("add:", 0), 0u) << m;
  EXPECT_NE(m.find("[2, 3]"), std::string::npos) << m;
  EXPECT_NE(m.find("[4]"), std::string::npos) << m;
  m = error_message<ShapeError>([] { T::mul(Tensor::zeros({2, 3}), Tensor::zeros({3, 3})); });
  EXPECT_NE(m.find("[3, 3]"), std::string::npos) << m;
  m = error_message<ShapeError>([] { T::add(Tensor(), Tensor::zeros({1})); });
  EXPECT_NE(m.find("undefined"), std::string::npos) << m;
  EXPECT_EQ(T::broadcast_shapes({2, 1, 3}, {4, 1}), (Shape{2, 4, 3}));
  EXPECT_EQ(T::broadcast_shapes({}, {5}), (Shape{5}));
}

TEST(SumToShape, IsTheInverseOfBroadcasting) {
  Rng rng(5);
  const Tensor g = T::randn({2, 4, 3}, rng);
  // To [3]: sum over dims 0 and 1.
  Tensor s3 = T::sum_to_shape(g, {3});
  ASSERT_EQ(s3.shape(), (Shape{3}));
  for (int k = 0; k < 3; ++k) {
    double ref = 0;
    for (int i = 0; i < 8; ++i) ref += g.data()[i * 3 + k];
    EXPECT_NEAR(s3.data()[k], ref, 1e-5);
  }
  // To [2,1,3]: sum over dim 1.
  Tensor a = T::sum_to_shape(g, {2, 1, 3});
  ASSERT_EQ(a.shape(), (Shape{2, 1, 3}));
  for (int i = 0; i < 2; ++i)
    for (int k = 0; k < 3; ++k) {
      double ref = 0;
      for (int j = 0; j < 4; ++j) ref += g.data()[(i * 4 + j) * 3 + k];
      EXPECT_NEAR(a.data()[i * 3 + k], ref, 1e-5);
    }
  // To [4,1]: sum over dims 0 and 2.
  Tensor b = T::sum_to_shape(g, {4, 1});
  ASSERT_EQ(b.shape(), (Shape{4, 1}));
  for (int j = 0; j < 4; ++j) {
    double ref = 0;
    for (int i = 0; i < 2; ++i)
      for (int k = 0; k < 3; ++k) ref += g.data()[(i * 4 + j) * 3 + k];
    EXPECT_NEAR(b.data()[j], ref, 1e-5);
  }
  // To a scalar: the total.
  Tensor s = T::sum_to_shape(g, {});
  ASSERT_EQ(s.ndim(), 0);
  EXPECT_NEAR(s.item(), T::sum_all(g).item(), 1e-5);
  // Same shape: unchanged.
  EXPECT_EQ(T::sum_to_shape(g, {2, 4, 3}).to_vector(), g.to_vector());
  // Adjointness: <broadcast(x), g> == <x, sum_to_shape(g)>.
  const Tensor x = T::randn({4, 1}, rng);
  const Tensor bx = T::add(Tensor::zeros({2, 4, 3}), x);
  EXPECT_NEAR(T::sum_all(T::mul(bx, g)).item(), T::sum_all(T::mul(x, b)).item(), 1e-4);
  // Many rows: crosses the fixed row chunks.
  const Tensor big = T::randn({1000, 5}, rng);
  Tensor col = T::sum_to_shape(big, {5});
  for (int k = 0; k < 5; ++k) {
    double ref = 0;
    for (int i = 0; i < 1000; ++i) ref += big.data()[i * 5 + k];
    EXPECT_NEAR(col.data()[k], ref, 1e-3);
  }
  std::string m = error_message<ShapeError>([&] { T::sum_to_shape(g, {5}); });
  EXPECT_NE(m.find("sum_to_shape"), std::string::npos) << m;
}

// ---- Reductions.

TEST(Reductions, SumAndMeanAlongDims) {
  const Tensor x = iota({2, 3, 4});
  // sum over dim 1: out[i,k] = sum_j x[i,j,k].
  Tensor s1 = T::sum(x, 1);
  ASSERT_EQ(s1.shape(), (Shape{2, 4}));
  for (int i = 0; i < 2; ++i)
    for (int k = 0; k < 4; ++k) {
      float ref = 0;
      for (int j = 0; j < 3; ++j) ref += x.data()[(i * 3 + j) * 4 + k];
      EXPECT_EQ(s1.data()[i * 4 + k], ref);
    }
  EXPECT_EQ(T::sum(x, 1, true).shape(), (Shape{2, 1, 4}));
  EXPECT_EQ(T::sum(x, 1, true).to_vector(), s1.to_vector());
  expect_values(T::sum(x, 0), {3, 4}, {12, 14, 16, 18, 20, 22, 24, 26, 28, 30, 32, 34});
  expect_values(T::sum(x, -1), {2, 3}, {6, 22, 38, 54, 70, 86});
  expect_values(T::sum(x, 2, true), {2, 3, 1}, {6, 22, 38, 54, 70, 86});
  expect_values(T::mean(x, -1), {2, 3}, {1.5f, 5.5f, 9.5f, 13.5f, 17.5f, 21.5f});
  expect_values(T::mean(x, 0, true), {1, 3, 4}, {6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17});
  expect_values(T::sum(Tensor::from_vector({3}, {1, 2, 3}), 0), {}, {6});
  EXPECT_NE(error_message<ShapeError>([&] { T::sum(x, 3); }).find("out of range"), std::string::npos);
  EXPECT_NE(error_message<ShapeError>([&] { T::mean(x, -4); }).find("mean"), std::string::npos);
  EXPECT_NE(error_message<ShapeError>([] { T::mean(Tensor::zeros({2, 0}), 1); }).find("empty"), std::string::npos);
}

TEST(Reductions, SumAllAndMeanAll) {
  const Tensor x = iota({3, 4});
  Tensor s = T::sum_all(x);
  EXPECT_EQ(s.ndim(), 0);
  EXPECT_EQ(s.item(), 66.0f);
  EXPECT_EQ(T::mean_all(x).item(), 5.5f);
  EXPECT_EQ(T::sum_all(Tensor::zeros({0})).item(), 0.0f);
  EXPECT_THROW(T::mean_all(Tensor::zeros({0})), ShapeError);
  // Accurate over many elements (double accumulation): 1e6 values of 0.1.
  Tensor many = Tensor::full({1000, 1000}, 0.1f);
  EXPECT_NEAR(T::sum_all(many).item(), 1e6 * static_cast<double>(0.1f), 0.01);
}

TEST(Reductions, MaxAlongDimsWithIndices) {
  const Tensor x = Tensor::from_vector({2, 3}, {1, 5, 5, -2, -7, -1});
  T::MaxResult r = T::max(x, 1);
  expect_values(r.values, {2}, {5, -1});
  EXPECT_EQ(r.indices, (std::vector<int64_t>{1, 2}));  // first index of a tie
  T::MaxResult c = T::max(x, 0, true);
  expect_values(c.values, {1, 3}, {1, 5, 5});
  EXPECT_EQ(c.indices, (std::vector<int64_t>{0, 0, 0}));
  // Middle dim of a 3-D tensor against a loop.
  Rng rng(6);
  const Tensor y = T::randn({2, 5, 3}, rng);
  T::MaxResult m = T::max(y, -2);
  ASSERT_EQ(m.values.shape(), (Shape{2, 3}));
  for (int i = 0; i < 2; ++i)
    for (int k = 0; k < 3; ++k) {
      int best = 0;
      for (int j = 1; j < 5; ++j)
        if (y.data()[(i * 5 + j) * 3 + k] > y.data()[(i * 5 + best) * 3 + k]) best = j;
      EXPECT_EQ(m.indices[static_cast<size_t>(i * 3 + k)], best);
      EXPECT_EQ(m.values.data()[i * 3 + k], y.data()[(i * 5 + best) * 3 + k]);
    }
  EXPECT_THROW(T::max(Tensor::zeros({2, 0}), 1), ShapeError);
}

// ---- Softmax.

std::vector<double> softmax_row(const std::vector<double>& x, const std::vector<int>& allowed) {
  double mx = -1e300;
  for (size_t i = 0; i < x.size(); ++i)
    if (allowed[i]) mx = std::max(mx, x[i]);
  double s = 0;
  for (size_t i = 0; i < x.size(); ++i)
    if (allowed[i]) s += std::exp(x[i] - mx);
  std::vector<double> out(x.size(), 0.0);
  for (size_t i = 0; i < x.size(); ++i)
    if (allowed[i]) out[i] = std::exp(x[i] - mx) / s;
  return out;
}

TEST(Softmax, UnmaskedMatchesHandComputed) {
  const Tensor x = Tensor::from_vector({2, 3}, {1, 2, 3, 1000, 1000, 1000});
  Tensor y = T::softmax(x);
  const double z = std::exp(1.0) + std::exp(2.0) + std::exp(3.0);
  expect_values(y, {2, 3},
                {static_cast<float>(std::exp(1.0) / z), static_cast<float>(std::exp(2.0) / z),
                 static_cast<float>(std::exp(3.0) / z), 1.0f / 3, 1.0f / 3, 1.0f / 3});
  Tensor ly = T::log_softmax(x);
  expect_values(ly, {2, 3},
                {static_cast<float>(1 - std::log(z)), static_cast<float>(2 - std::log(z)),
                 static_cast<float>(3 - std::log(z)), -std::log(3.0f), -std::log(3.0f), -std::log(3.0f)},
                1e-4f);  // x - logsumexp at x = 1000 carries float rounding of ~6e-5
  // Rows sum to 1 for random inputs (and log_softmax = log(softmax)).
  Rng rng(7);
  const Tensor r = T::randn({4, 5, 6}, rng, 3.0f);
  Tensor sr = T::softmax(r);
  Tensor sums = T::sum(sr, -1);
  for (float v : sums.to_vector()) EXPECT_NEAR(v, 1.0f, 1e-5f);
  EXPECT_TRUE(T::allclose(T::log(sr), T::log_softmax(r), 1e-4f, 1e-5f));
}

TEST(Softmax, MaskedEntriesAreExactlyZeroAndMinusInfinity) {
  Rng rng(8);
  const Tensor x = T::randn({2, 3, 4}, rng);
  // A trailing-shape mask [3, 4] broadcast over the leading dimension; row 2 fully masked.
  const std::vector<int> mv = {1, 0, 1, 1, 0, 0, 0, 1, 0, 0, 0, 0};
  Tensor mask = Tensor::empty({3, 4});
  for (int i = 0; i < 12; ++i) mask.data()[i] = static_cast<float>(mv[static_cast<size_t>(i)]);
  Tensor y = T::softmax(x, mask);
  Tensor ly = T::log_softmax(x, mask);
  for (int b = 0; b < 2; ++b)
    for (int r = 0; r < 3; ++r) {
      std::vector<double> row;
      std::vector<int> allowed;
      for (int c = 0; c < 4; ++c) {
        row.push_back(x.data()[(b * 3 + r) * 4 + c]);
        allowed.push_back(mv[static_cast<size_t>(r * 4 + c)]);
      }
      const auto ref = softmax_row(row, allowed);
      for (int c = 0; c < 4; ++c) {
        const int at = (b * 3 + r) * 4 + c;
        ASSERT_FALSE(std::isnan(y.data()[at]));
        ASSERT_FALSE(std::isnan(ly.data()[at]));
        if (!allowed[static_cast<size_t>(c)]) {
          EXPECT_EQ(y.data()[at], 0.0f);
          EXPECT_EQ(ly.data()[at], -kInf);
        } else {
          EXPECT_NEAR(y.data()[at], ref[static_cast<size_t>(c)], 1e-6);
          EXPECT_NEAR(ly.data()[at], std::log(ref[static_cast<size_t>(c)]), 1e-5);
        }
      }
    }
  // Row 1 has a single allowed entry: probability exactly 1, log-probability 0.
  EXPECT_EQ(y.data()[7], 1.0f);
  EXPECT_EQ(ly.data()[7], 0.0f);
  // A full-shape mask gives the same as the broadcast one.
  Tensor full_mask = T::add(Tensor::zeros({2, 3, 4}), mask);
  EXPECT_EQ(T::softmax(x, full_mask).to_vector(), y.to_vector());
  // Masked entries do not influence the result even when huge.
  Tensor x2 = x.clone();
  x2.data()[1] = 1e30f;
  EXPECT_EQ(T::softmax(x2, mask).to_vector(), y.to_vector());
}

TEST(Softmax, FullyMaskedRowGivesZerosAndMinusInfinityNotNaN) {
  const Tensor x = Tensor::from_vector({2, 2}, {1, 2, 3, 4});
  const Tensor mask = Tensor::from_vector({2, 2}, {0, 0, 1, 1});
  Tensor y = T::softmax(x, mask);
  Tensor ly = T::log_softmax(x, mask);
  EXPECT_EQ(y.data()[0], 0.0f);
  EXPECT_EQ(y.data()[1], 0.0f);
  EXPECT_EQ(ly.data()[0], -kInf);
  EXPECT_EQ(ly.data()[1], -kInf);
  EXPECT_NEAR(y.data()[2] + y.data()[3], 1.0f, 1e-6f);
  // Backward through a fully masked row: zero gradient, no NaN.
  Tensor dy = Tensor::from_vector({2, 2}, {1, -1, 2, 0.5f});
  Tensor dx = T::softmax_backward(y, dy);
  Tensor dlx = T::log_softmax_backward(ly, dy);
  EXPECT_EQ(dx.data()[0], 0.0f);
  EXPECT_EQ(dx.data()[1], 0.0f);
  EXPECT_EQ(dlx.data()[0], 0.0f);
  EXPECT_EQ(dlx.data()[1], 0.0f);
  for (float v : dx.to_vector()) EXPECT_FALSE(std::isnan(v));
  for (float v : dlx.to_vector()) EXPECT_FALSE(std::isnan(v));
}

TEST(Softmax, BackwardsMatchTheFormulas) {
  Rng rng(9);
  const Tensor x = T::randn({3, 5}, rng);
  const Tensor mask = Tensor::from_vector({5}, {1, 1, 0, 1, 1});
  const Tensor dy = T::randn({3, 5}, rng);
  Tensor y = T::softmax(x, mask);
  Tensor dx = T::softmax_backward(y, dy);
  Tensor ly = T::log_softmax(x, mask);
  Tensor dlx = T::log_softmax_backward(ly, dy);
  for (int r = 0; r < 3; ++r) {
    double dot = 0, gs = 0;
    for (int c = 0; c < 5; ++c) {
      dot += static_cast<double>(y.data()[r * 5 + c]) * dy.data()[r * 5 + c];
      if (mask.data()[c] != 0) gs += dy.data()[r * 5 + c];
    }
    for (int c = 0; c < 5; ++c) {
      const int at = r * 5 + c;
      EXPECT_NEAR(dx.data()[at], y.data()[at] * (dy.data()[at] - dot), 1e-6);
      const double want = mask.data()[c] != 0 ? dy.data()[at] - y.data()[at] * gs : 0.0;
      EXPECT_NEAR(dlx.data()[at], want, 1e-5);
    }
  }
  EXPECT_THROW(T::softmax_backward(y, Tensor::zeros({5, 3})), ShapeError);
}

TEST(Softmax, ShapeErrors) {
  EXPECT_NE(error_message<ShapeError>([] { T::softmax(Tensor::scalar(1.0f)); }).find("softmax"), std::string::npos);
  const std::string m = error_message<ShapeError>([] { T::log_softmax(Tensor::zeros({2, 3}), Tensor::ones({2})); });
  EXPECT_NE(m.find("log_softmax"), std::string::npos) << m;
  EXPECT_NE(m.find("[2]"), std::string::npos) << m;
  EXPECT_THROW(T::softmax(Tensor::zeros({2, 3}), Tensor::ones({3, 3})), ShapeError);
}

// ---- Indexing and layout.

TEST(Indexing, GatherAndScatterAdd) {
  const Tensor x = iota({2, 3});  // [[0,1,2],[3,4,5]]
  // Along dim 1: out[i,j] = x[i, index[i,j]].
  Tensor g1 = T::gather(x, 1, {2, 0, 1, 1}, {2, 2});
  expect_values(g1, {2, 2}, {2, 0, 4, 4});
  // Along dim 0: out[i,j] = x[index[i,j], j].
  Tensor g0 = T::gather(x, 0, {1, 0, 1}, {1, 3});
  expect_values(g0, {1, 3}, {3, 1, 5});
  // scatter_add sums repeated indices.
  Tensor s = T::scatter_add({2, 3}, 1, {2, 0, 1, 1}, Tensor::from_vector({2, 2}, {10, 20, 30, 40}));
  expect_values(s, {2, 3}, {20, 0, 10, 0, 70, 0});
  // Adjointness on a 3-D tensor along the middle dim: <gather(x), y> == <x, scatter_add(y)>.
  Rng rng(10);
  const Tensor a = T::randn({2, 4, 3}, rng);
  std::vector<int64_t> idx;
  for (int i = 0; i < 2 * 5 * 3; ++i) idx.push_back(static_cast<int64_t>(rng.below(4)));
  const Tensor y = T::randn({2, 5, 3}, rng);
  Tensor ga = T::gather(a, -2, idx, {2, 5, 3});
  for (int i = 0; i < 2; ++i)
    for (int l = 0; l < 5; ++l)
      for (int k = 0; k < 3; ++k) {
        const int at = (i * 5 + l) * 3 + k;
        EXPECT_EQ(ga.data()[at], a.data()[(i * 4 + idx[static_cast<size_t>(at)]) * 3 + k]);
      }
  EXPECT_NEAR(T::sum_all(T::mul(ga, y)).item(), T::sum_all(T::mul(a, T::scatter_add({2, 4, 3}, 1, idx, y))).item(),
              1e-4);
  // Errors.
  std::string m = error_message<ShapeError>([&] { T::gather(x, 1, {3, 0}, {2, 1}); });
  EXPECT_NE(m.find("index 3 out of range"), std::string::npos) << m;
  m = error_message<ShapeError>([&] { T::gather(x, 1, {0, 0}, {1, 2}); });
  EXPECT_NE(m.find("outside dimension"), std::string::npos) << m;
  m = error_message<ShapeError>([&] { T::gather(x, 1, {0}, {2, 1}); });
  EXPECT_NE(m.find("index holds 1"), std::string::npos) << m;
  m = error_message<ShapeError>([&] { T::gather(x, 1, {0, 0}, {2}); });
  EXPECT_NE(m.find("rank"), std::string::npos) << m;
  EXPECT_THROW(T::gather(x, 1, {-1, 0}, {2, 1}), ShapeError);
}

TEST(Layout, TransposeMatchesLoops) {
  const Tensor x = iota({2, 3});
  expect_values(T::transpose(x, 0, 1), {3, 2}, {0, 3, 1, 4, 2, 5});
  // 4-D, swapping non-adjacent dims 0 and 2 (and via negative dims).
  const Tensor y = iota({2, 3, 4, 5});
  Tensor t = T::transpose(y, 2, -4);
  ASSERT_EQ(t.shape(), (Shape{4, 3, 2, 5}));
  for (int a = 0; a < 2; ++a)
    for (int b = 0; b < 3; ++b)
      for (int c = 0; c < 4; ++c)
        for (int d = 0; d < 5; ++d)
          ASSERT_EQ(t.data()[((c * 3 + b) * 2 + a) * 5 + d], y.data()[((a * 3 + b) * 4 + c) * 5 + d]);
  // Adjacent inner dims 1, 2.
  Tensor u = T::transpose(y, 1, 2);
  ASSERT_EQ(u.shape(), (Shape{2, 4, 3, 5}));
  for (int a = 0; a < 2; ++a)
    for (int b = 0; b < 3; ++b)
      for (int c = 0; c < 4; ++c)
        for (int d = 0; d < 5; ++d)
          ASSERT_EQ(u.data()[((a * 4 + c) * 3 + b) * 5 + d], y.data()[((a * 3 + b) * 4 + c) * 5 + d]);
  // Transposing twice is the identity; same dim is a copy.
  EXPECT_EQ(T::transpose(u, 1, 2).to_vector(), y.to_vector());
  Tensor same = T::transpose(x, 1, 1);
  EXPECT_EQ(same.to_vector(), x.to_vector());
  EXPECT_FALSE(same.shares_storage_with(x));
  EXPECT_THROW(T::transpose(x, 0, 2), ShapeError);
}

TEST(Layout, SliceConcatAndCopyIntoSlice) {
  const Tensor x = iota({2, 4, 3});
  Tensor s = T::slice(x, 1, 1, 3);
  ASSERT_EQ(s.shape(), (Shape{2, 2, 3}));
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 2; ++j)
      for (int k = 0; k < 3; ++k) EXPECT_EQ(s.data()[(i * 2 + j) * 3 + k], x.data()[(i * 4 + j + 1) * 3 + k]);
  expect_values(T::slice(x, -1, 2, 3), {2, 4, 1}, {2, 5, 8, 11, 14, 17, 20, 23});
  EXPECT_EQ(T::slice(x, 0, 1, 1).numel(), 0);
  std::string m = error_message<ShapeError>([&] { T::slice(x, 1, 2, 5); });
  EXPECT_NE(m.find("[2, 5)"), std::string::npos) << m;
  EXPECT_NE(m.find("[2, 4, 3]"), std::string::npos) << m;

  // concat undoes slicing, along an inner dim.
  Tensor c = T::concat({T::slice(x, 1, 0, 1), T::slice(x, 1, 1, 3), T::slice(x, 1, 3, 4)}, 1);
  EXPECT_EQ(c.shape(), x.shape());
  EXPECT_EQ(c.to_vector(), x.to_vector());
  expect_values(T::concat({Tensor::from_vector({1, 2}, {1, 2}), Tensor::from_vector({2, 2}, {3, 4, 5, 6})}, 0), {3, 2},
                {1, 2, 3, 4, 5, 6});
  expect_values(T::concat({Tensor::from_vector({2, 1}, {1, 2}), Tensor::from_vector({2, 2}, {3, 4, 5, 6})}, -1), {2, 3},
                {1, 3, 4, 2, 5, 6});
  m = error_message<ShapeError>([] { T::concat({Tensor::zeros({2, 3}), Tensor::zeros({3, 3})}, 1); });
  EXPECT_NE(m.find("differ outside dimension"), std::string::npos) << m;
  EXPECT_THROW(T::concat({}, 0), ShapeError);
  EXPECT_THROW(T::concat({Tensor::zeros({2}), Tensor::zeros({2, 1})}, 0), ShapeError);

  // copy_into_slice writes only its range, in place.
  Tensor dst = Tensor::zeros({2, 4});
  T::copy_into_slice(dst, 1, 1, Tensor::from_vector({2, 2}, {1, 2, 3, 4}));
  expect_values(dst, {2, 4}, {0, 1, 2, 0, 0, 3, 4, 0});
  m = error_message<ShapeError>([&] { T::copy_into_slice(dst, 1, 3, Tensor::zeros({2, 2})); });
  EXPECT_NE(m.find("does not fit"), std::string::npos) << m;
  EXPECT_THROW(T::copy_into_slice(dst, 1, 0, Tensor::zeros({3, 2})), ShapeError);
}

TEST(Comparisons, AllcloseAndMaxAbsDiff) {
  const Tensor a = Tensor::from_vector({3}, {1, 2, 3});
  EXPECT_TRUE(T::allclose(a, a));
  EXPECT_FALSE(T::allclose(a, Tensor::from_vector({3}, {1, 2, 3.1f})));
  EXPECT_FALSE(T::allclose(a, Tensor::from_vector({1, 3}, {1, 2, 3})));
  EXPECT_FALSE(T::allclose(a, Tensor::from_vector({3}, {1, 2, std::nanf("")})));
  EXPECT_TRUE(T::allclose(Tensor::full({1}, -kInf), Tensor::full({1}, -kInf)));
  EXPECT_FLOAT_EQ(T::max_abs_diff(a, Tensor::from_vector({3}, {1.5f, 2, 1})), 2.0f);
  EXPECT_THROW(T::max_abs_diff(a, Tensor::zeros({2})), ShapeError);
}

}  // namespace
