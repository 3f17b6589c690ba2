// A central-difference gradient check for every differentiable op in autograd/functions.h, and
// proof that the checker catches a wrong backward.
#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "tensor/ops.h"
#include "tensor/random.h"

namespace {

namespace ag = grevit::autograd;
namespace T = grevit::tensor;
using ag::Variable;
using T::Rng;
using T::Shape;
using T::Tensor;
using Vars = std::vector<Variable>;
using Fn = std::function<Variable(const Vars&)>;

Tensor randn(const Shape& s, uint64_t seed, float stddev = 1.0f) {
  Rng rng(seed);
  return T::randn(s, rng, stddev);
}

// Normal values pushed at least `gap` away from zero (for relu's kink, and for divisors).
Tensor away_from_zero(const Shape& s, uint64_t seed, float gap) {
  Tensor t = randn(s, seed);
  for (int64_t i = 0; i < t.numel(); ++i) t.data()[i] += t.data()[i] >= 0 ? gap : -gap;
  return t;
}

// Uniform in [lo, hi): positive inputs for log, sqrt and pow.
Tensor positive(const Shape& s, uint64_t seed, float lo = 0.5f, float hi = 2.0f) {
  Rng rng(seed);
  return T::uniform(s, rng, lo, hi);
}

#define EXPECT_GRADCHECK(f, ...)                                  \
  do {                                                            \
    const ag::GradCheckResult r_ = ag::gradcheck(f, __VA_ARGS__); \
    EXPECT_TRUE(r_.ok) << r_.message;                             \
  } while (0)

// ---- Elementwise.

TEST(GradCheck, AddSubMulDivSameShape) {
  const std::vector<Tensor> in{randn({2, 3}, 1), away_from_zero({2, 3}, 2, 0.5f)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::add(v[0], v[1]); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::sub(v[0], v[1]); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::mul(v[0], v[1]); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::div(v[0], v[1]); }, in);
  // The operators are the same ops.
  EXPECT_GRADCHECK([](const Vars& v) { return (v[0] * v[1] - v[0]) / v[1] + (-v[0]); }, in);
}

TEST(GradCheck, BinaryOpsWithBroadcasting) {
  // Suffix (bias-like), scalar, and general [2,1,3] with [4,1], each operand order.
  const std::vector<std::pair<Shape, Shape>> shapes{
      {{2, 3, 4}, {4}}, {{4}, {2, 3, 4}}, {{2, 3}, {}}, {{}, {2, 3}}, {{2, 1, 3}, {4, 1}}, {{3, 1}, {1, 4}}};
  uint64_t seed = 10;
  for (const auto& [sa, sb] : shapes) {
    const std::vector<Tensor> in{randn(sa, seed++), away_from_zero(sb, seed++, 0.5f)};
    const std::string tag = T::shape_string(sa) + " op " + T::shape_string(sb);
    for (int op = 0; op < 4; ++op) {
      const ag::GradCheckResult r = ag::gradcheck(
          [op](const Vars& v) {
            switch (op) {
              case 0:
                return ag::add(v[0], v[1]);
              case 1:
                return ag::sub(v[0], v[1]);
              case 2:
                return ag::mul(v[0], v[1]);
              default:
                return ag::div(v[0], v[1]);
            }
          },
          in);
      EXPECT_TRUE(r.ok) << tag << " op " << op << ": " << r.message;
    }
  }
}

TEST(GradCheck, ScalarOpsAndNeg) {
  const std::vector<Tensor> in{randn({3, 2}, 20)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::add_scalar(v[0], 3.0f); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::mul_scalar(v[0], -2.5f); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::neg(v[0]); }, in);
}

TEST(GradCheck, UnaryMath) {
  const std::vector<Tensor> x{randn({2, 4}, 21)};
  const std::vector<Tensor> p{positive({2, 4}, 22)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::exp(v[0]); }, x);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::log(v[0]); }, p);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::sqrt(v[0]); }, p);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::pow(v[0], 3.0f); }, x);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::pow(v[0], 1.5f); }, p);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::pow(v[0], -1.0f); }, p);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::tanh(v[0]); }, x);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::sigmoid(v[0]); }, x);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::relu(v[0]); }, std::vector<Tensor>{away_from_zero({2, 4}, 23, 0.1f)});
  EXPECT_GRADCHECK([](const Vars& v) { return ag::gelu(v[0]); }, std::vector<Tensor>{randn({2, 4}, 24, 2.0f)});
}

// ---- Reductions.

TEST(GradCheck, SumAndMeanAlongDims) {
  const std::vector<Tensor> in{randn({2, 3, 4}, 30)};
  for (int dim : {0, 1, 2, -1})
    for (bool keepdim : {false, true}) {
      const std::string tag = "dim " + std::to_string(dim) + " keepdim " + std::to_string(keepdim);
      auto rs = ag::gradcheck([=](const Vars& v) { return ag::sum(v[0], dim, keepdim); }, in);
      EXPECT_TRUE(rs.ok) << "sum " << tag << ": " << rs.message;
      auto rm = ag::gradcheck([=](const Vars& v) { return ag::mean(v[0], dim, keepdim); }, in);
      EXPECT_TRUE(rm.ok) << "mean " << tag << ": " << rm.message;
    }
  // A 1-D input reduces to a scalar.
  EXPECT_GRADCHECK([](const Vars& v) { return ag::sum(v[0], 0); }, std::vector<Tensor>{randn({5}, 31)});
}

TEST(GradCheck, SumAllAndMeanAll) {
  const std::vector<Tensor> in{randn({3, 4}, 32)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::sum_all(v[0]); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::mean_all(v[0]); }, in);
  // Values: d sum_all = 1, d mean_all = 1/n.
  Variable x(randn({3, 4}, 33), true);
  ag::mean_all(x).backward();
  for (float g : x.grad().to_vector()) EXPECT_FLOAT_EQ(g, 1.0f / 12.0f);
}

// ---- Softmax family.

TEST(GradCheck, SoftmaxWithAndWithoutMask) {
  const std::vector<Tensor> in{randn({2, 3, 5}, 40)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::softmax(v[0]); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::log_softmax(v[0]); }, in);
  // Trailing-shape mask [3, 5] with a fully masked row (softmax: zeros there, zero gradient).
  const Tensor mask = Tensor::from_vector({3, 5}, {1, 0, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1, 0, 1, 1});
  EXPECT_GRADCHECK([mask](const Vars& v) { return ag::softmax(v[0], mask); }, in);
  Variable x(in[0].clone(), true);
  ag::sum_all(ag::mul(ag::softmax(x, mask), Variable(randn({2, 3, 5}, 41)))).backward();
  for (int b = 0; b < 2; ++b)
    for (int c = 0; c < 5; ++c) {
      EXPECT_EQ(x.grad().data()[(b * 3 + 0) * 5 + 1], 0.0f);
      EXPECT_EQ(x.grad().data()[(b * 3 + 1) * 5 + c], 0.0f);  // the fully masked row
    }
}

TEST(GradCheck, LogSoftmaxWithMask) {
  // log_softmax is -inf at masked entries, so check it through the allowed entries only
  // (each row allows three: gathered along the last dimension).
  const Tensor mask = Tensor::from_vector({2, 5}, {1, 0, 1, 1, 0, 0, 1, 1, 0, 1});
  const std::vector<int64_t> allowed{0, 2, 3, 1, 2, 4};
  const std::vector<Tensor> in{randn({2, 5}, 42)};
  EXPECT_GRADCHECK(
      [&](const Vars& v) { return ag::gather(ag::log_softmax(v[0], mask), 1, allowed, {2, 3}); }, in);
  // Masked inputs get exactly zero gradient, with no NaN.
  Variable x(in[0].clone(), true);
  ag::sum_all(ag::gather(ag::log_softmax(x, mask), 1, allowed, {2, 3})).backward();
  for (int64_t i : {1, 4, 5, 8}) EXPECT_EQ(x.grad().data()[i], 0.0f);
  for (float g : x.grad().to_vector()) EXPECT_FALSE(std::isnan(g));
}

// ---- Products and layers.

TEST(GradCheck, MatmulAllTransposeCombinations) {
  const int64_t M = 3, K = 4, N = 2, B = 2;
  uint64_t seed = 50;
  for (int ta = 0; ta < 2; ++ta)
    for (int tb = 0; tb < 2; ++tb) {
      const Shape sa = ta ? Shape{K, M} : Shape{M, K};
      const Shape sb = tb ? Shape{N, K} : Shape{K, N};
      const Shape sa3{B, sa[0], sa[1]}, sb3{B, sb[0], sb[1]};
      auto f = [ta, tb](const Vars& v) { return ag::matmul(v[0], v[1], ta != 0, tb != 0); };
      const std::string tag = "ta=" + std::to_string(ta) + " tb=" + std::to_string(tb);
      auto r2 = ag::gradcheck(f, {randn(sa, seed++), randn(sb, seed++)});
      EXPECT_TRUE(r2.ok) << "2-D " << tag << ": " << r2.message;
      auto r3 = ag::gradcheck(f, {randn(sa3, seed++), randn(sb3, seed++)});
      EXPECT_TRUE(r3.ok) << "batched " << tag << ": " << r3.message;
      ag::GradCheckResult r32;
      EXPECT_NO_THROW(r32 = ag::gradcheck(f, {randn(sa3, seed++), randn(sb, seed++)})) << "3-D x 2-D " << tag;
      EXPECT_TRUE(r32.ok) << "3-D x 2-D " << tag << ": " << r32.message;
    }
}

TEST(GradCheck, LinearWithAndWithoutBias) {
  const std::vector<Tensor> in{randn({3, 4}, 60), randn({2, 4}, 61), randn({2}, 62)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::linear(v[0], v[1], v[2]); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::linear(v[0], v[1], Variable()); },
                   std::vector<Tensor>{in[0], in[1]});
  // A 3-D input.
  EXPECT_GRADCHECK([](const Vars& v) { return ag::linear(v[0], v[1], v[2]); },
                   std::vector<Tensor>{randn({2, 3, 4}, 63), in[1], in[2]});
  // With a residual added, with and without bias.
  EXPECT_GRADCHECK([](const Vars& v) { return ag::linear_residual(v[0], v[1], v[2], v[3]); },
                   std::vector<Tensor>{randn({2, 3, 4}, 64), in[1], in[2], randn({2, 3, 2}, 65)});
  EXPECT_GRADCHECK([](const Vars& v) { return ag::linear_residual(v[0], v[1], Variable(), v[2]); },
                   std::vector<Tensor>{in[0], in[1], randn({3, 2}, 66)});
}

TEST(GradCheck, LinearWithAConstantInputStillGivesWeightGradients) {
  // x needs no gradient (dx is skipped): the weight and bias gradients are unchanged.
  const Tensor xv = randn({5, 3}, 64), wv = randn({2, 3}, 65), bv = randn({2}, 66);
  Variable x1(xv, false), w1(wv.clone(), true), b1(bv.clone(), true);
  Variable x2(xv, true), w2(wv.clone(), true), b2(bv.clone(), true);
  ag::sum_all(ag::linear(x1, w1, b1)).backward();
  ag::sum_all(ag::linear(x2, w2, b2)).backward();
  EXPECT_FALSE(x1.has_grad());
  EXPECT_EQ(w1.grad().to_vector(), w2.grad().to_vector());
  EXPECT_EQ(b1.grad().to_vector(), b2.grad().to_vector());
  for (float g : b1.grad().to_vector()) EXPECT_FLOAT_EQ(g, 5.0f);
}

TEST(GradCheck, LayerNorm) {
  const std::vector<Tensor> in{randn({3, 6}, 70, 1.5f), T::add_scalar(randn({6}, 71, 0.5f), 1.0f), randn({6}, 72)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::layer_norm(v[0], v[1], v[2]); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::layer_norm(v[0], v[1], v[2], 1e-3f); },
                   std::vector<Tensor>{randn({2, 2, 5}, 73), T::add_scalar(randn({5}, 74, 0.5f), 1.0f), randn({5}, 75)});
}

// ---- Layout and indexing.

TEST(GradCheck, ReshapeTransposeSlice) {
  const std::vector<Tensor> in{randn({2, 3, 4}, 80)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::reshape(v[0], {4, -1}); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::transpose(v[0], 0, 2); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::transpose(v[0], -1, 1); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::slice(v[0], 1, 1, 3); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::slice(v[0], -1, 0, 1); }, in);
}

TEST(GradCheck, Concat) {
  const std::vector<Tensor> in{randn({2, 1, 3}, 81), randn({2, 2, 3}, 82), randn({2, 3, 3}, 83)};
  EXPECT_GRADCHECK([](const Vars& v) { return ag::concat(v, 1); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::concat({v[0], v[0]}, -1); }, std::vector<Tensor>{in[0]});
}

TEST(GradCheck, GatherWithRepeatedIndices) {
  const std::vector<Tensor> in{randn({2, 4, 3}, 84)};
  std::vector<int64_t> idx{0, 3, 3, 1, 2, 2, 0, 1, 3, 3, 3, 0, 2, 2, 1, 0, 0, 0};
  EXPECT_GRADCHECK([&](const Vars& v) { return ag::gather(v[0], 1, idx, {2, 3, 3}); }, in);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::gather(v[0], 2, {2, 2, 0, 1, 1, 1, 0, 0}, {2, 4, 1}); }, in);
}

TEST(GradCheck, CompositeGraph) {
  // A small network of many ops, with fan-out of x and W.
  const std::vector<Tensor> in{randn({3, 4}, 90), randn({4, 4}, 91, 0.5f)};
  EXPECT_GRADCHECK(
      [](const Vars& v) {
        Variable h = ag::tanh(ag::matmul(v[0], v[1]));
        Variable z = ag::add(h, ag::matmul(h, v[1], false, true));
        return ag::mean(ag::mul(ag::log_softmax(z), ag::softmax(v[0])), -1);
      },
      in);
}

// ---- The checker itself must catch wrong backwards.

// x * y with a backward that is wrong in a chosen way.
enum class Break { Doubled, DropsSecondInput, Correct };
Variable broken_mul(const Variable& a, const Variable& b, Break how) {
  Tensor va = a.value(), vb = b.value();
  return ag::make_result(
      T::mul(va, vb), {a, b},
      [va, vb, how](const Tensor& g) {
        Tensor da = T::mul(g, vb), db = T::mul(g, va);
        if (how == Break::Doubled) da = T::mul_scalar(da, 2.0f);
        if (how == Break::DropsSecondInput) db = Tensor();
        return std::vector<Tensor>{da, db};
      },
      "broken_mul");
}

TEST(GradCheckCatchesErrors, WrongBackwardsFailTheCheck) {
  const std::vector<Tensor> in{randn({2, 3}, 100), randn({2, 3}, 101)};
  const auto correct = ag::gradcheck([](const Vars& v) { return broken_mul(v[0], v[1], Break::Correct); }, in);
  EXPECT_TRUE(correct.ok) << correct.message;
  EXPECT_LT(correct.max_abs_error, 1e-3f);

  const auto doubled = ag::gradcheck([](const Vars& v) { return broken_mul(v[0], v[1], Break::Doubled); }, in);
  EXPECT_FALSE(doubled.ok);
  EXPECT_GT(doubled.max_abs_error, 0.05f);
  EXPECT_NE(doubled.message.find("input 0"), std::string::npos) << doubled.message;

  const auto dropped =
      ag::gradcheck([](const Vars& v) { return broken_mul(v[0], v[1], Break::DropsSecondInput); }, in);
  EXPECT_FALSE(dropped.ok);
  EXPECT_NE(dropped.message.find("input 1"), std::string::npos) << dropped.message;
  EXPECT_NE(dropped.message.find("analytic 0"), std::string::npos) << dropped.message;
}

TEST(GradCheckCatchesErrors, ASignErrorInOneElementIsCaught) {
  // Only one element of the gradient is wrong: the checker compares element by element.
  const std::vector<Tensor> in{randn({3, 3}, 102)};
  auto f = [](const Vars& v) {
    Tensor x = v[0].value();
    return ag::make_result(
        T::tanh(x), {v[0]},
        [x](const Tensor& g) {
          Tensor d = T::mul(g, T::add_scalar(T::neg(T::mul(T::tanh(x), T::tanh(x))), 1.0f));
          d.data()[4] = -d.data()[4];
          return std::vector<Tensor>{d};
        },
        "tanh_with_one_wrong_sign");
  };
  const auto r = ag::gradcheck(f, in);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.message.find("element 4"), std::string::npos) << r.message;
}

}  // namespace
