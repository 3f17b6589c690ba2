// Gradient checks and hand-computed gradients for the ops of autograd/selection.h and
// autograd/axes.h, negative slice ends, the scalar operators, retain_graph and printing.
#include <gtest/gtest.h>

#include <cmath>
#include <sstream>
#include <string>
#include <vector>

#include "autograd/axes.h"
#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "autograd/selection.h"
#include "tensor/indexing.h"
#include "tensor/random.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::contains;
using grevit::test::error_message;

namespace ag = grevit::autograd;
namespace T = grevit::tensor;
using ag::Variable;
using T::Rng;
using T::Shape;
using T::Tensor;
using Vars = std::vector<Variable>;

Tensor randn(const Shape& s, uint64_t seed) {
  Rng rng(seed);
  return T::randn(s, rng);
}

// Normal values at least `gap` from zero: away from the kinks of abs and clamp.
Tensor away_from_zero(const Shape& s, uint64_t seed, float gap) {
  Tensor t = randn(s, seed);
  for (int64_t i = 0; i < t.numel(); ++i) t.data()[i] += t.data()[i] >= 0 ? gap : -gap;
  return t;
}

#define EXPECT_GRADCHECK(f, ...)                                  \
  do {                                                            \
    const ag::GradCheckResult r_ = ag::gradcheck(f, __VA_ARGS__); \
    EXPECT_TRUE(r_.ok) << r_.message;                             \
  } while (0)

// The gradient of sum(f(x)) at x, by one backward.
std::vector<float> grad_of_sum(const std::function<Variable(const Variable&)>& f, const Tensor& x) {
  Variable v(x.clone(), true);
  ag::sum_all(f(v)).backward();
  return v.grad().to_vector();
}

TEST(LibraryGradCheck, MaximumAndMinimumWithBroadcasting) {
  // b is a + a shifted column: no ties, so the gradient is smooth at the checked points.
  const Tensor a = randn({2, 3}, 1);
  const Tensor b = T::add(T::slice(a, 0, 0, 1), Tensor::from_vector({3}, {0.5f, -0.5f, 0.7f}));  // [1, 3]
  EXPECT_GRADCHECK([](const Vars& v) { return ag::maximum(v[0], v[1]); }, {a, b});
  EXPECT_GRADCHECK([](const Vars& v) { return ag::minimum(v[0], v[1]); }, {a, b});
  EXPECT_GRADCHECK([](const Vars& v) { return ag::maximum(v[1], v[0]); }, {a, b});
}

TEST(LibraryGrad, MaximumGoesToTheLargerAndSplitsATie) {
  Variable a(Tensor::from_vector({3}, {1, 5, 2}), true), b(Tensor::from_vector({3}, {3, 4, 2}), true);
  Variable m = ag::maximum(a, b);
  EXPECT_EQ(m.value().to_vector(), (std::vector<float>{3, 5, 2}));
  ag::sum_all(m).backward();
  EXPECT_EQ(a.grad().to_vector(), (std::vector<float>{0, 1, 0.5f}));
  EXPECT_EQ(b.grad().to_vector(), (std::vector<float>{1, 0, 0.5f}));
  Variable c(Tensor::from_vector({2}, {1, 5}), true);
  Variable n = ag::minimum(c, Variable(Tensor::scalar(3.0f)));  // a constant scalar broadcast
  EXPECT_EQ(n.value().to_vector(), (std::vector<float>{1, 3}));
  ag::sum_all(n).backward();
  EXPECT_EQ(c.grad().to_vector(), (std::vector<float>{1, 0}));
}

TEST(LibraryGradCheck, ClampAndAbs) {
  const Tensor x = Tensor::from_vector({2, 3}, {-2.0f, -0.5f, 0.3f, 0.8f, 1.6f, -1.3f});
  EXPECT_GRADCHECK([](const Vars& v) { return ag::clamp(v[0], -1.0f, 1.0f); }, {x});
  EXPECT_GRADCHECK([](const Vars& v) { return ag::abs(v[0]); }, {away_from_zero({2, 3}, 2, 0.1f)});
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return ag::clamp(v, -1.0f, 1.0f); }, x),
            (std::vector<float>{0, 1, 1, 1, 0, 0}));
  EXPECT_EQ(ag::clamp(Variable(x), -1.0f, 1.0f).value().to_vector(), (std::vector<float>{-1, -0.5f, 0.3f, 0.8f, 1, -1}));
  // abs: the sign, and 0 at 0.
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return ag::abs(v); }, Tensor::from_vector({3}, {-2, 0, 3})),
            (std::vector<float>{-1, 0, 1}));
  EXPECT_THROW(ag::clamp(Variable(x), 1.0f, -1.0f), T::ShapeError);
}

TEST(LibraryGradCheck, WhereRoutesTheGradient) {
  const Tensor cond = Tensor::from_vector({2, 1}, {1, 0});
  EXPECT_GRADCHECK([cond](const Vars& v) { return ag::where(cond, v[0], v[1]); }, {randn({2, 3}, 3), randn({3}, 4)});
  Variable a(Tensor::ones({2, 3}), true), b(Tensor::zeros({3}), true);
  Variable w = ag::where(cond, a, b);
  EXPECT_EQ(w.value().to_vector(), (std::vector<float>{1, 1, 1, 0, 0, 0}));
  ag::sum_all(w).backward();
  EXPECT_EQ(a.grad().to_vector(), (std::vector<float>{1, 1, 1, 0, 0, 0}));
  EXPECT_EQ(b.grad().to_vector(), (std::vector<float>{1, 1, 1}));  // row 1 of three columns, summed to [3]
}

TEST(LibraryGradCheck, MaxAndMinOverAnAxisGoToTheArgMax) {
  const Tensor x = randn({2, 3, 4}, 5);  // distinct values: the arg-max stays put under the check's steps
  for (int dim : {0, 1, 2, -1})
    for (bool keepdim : {false, true}) {
      auto rmax = ag::gradcheck([=](const Vars& v) { return ag::max(v[0], dim, keepdim).values; }, {x});
      EXPECT_TRUE(rmax.ok) << "max dim " << dim << ": " << rmax.message;
      auto rmin = ag::gradcheck([=](const Vars& v) { return ag::min(v[0], dim, keepdim).values; }, {x});
      EXPECT_TRUE(rmin.ok) << "min dim " << dim << ": " << rmin.message;
    }
  const Tensor m = Tensor::from_vector({2, 3}, {1, 7, 7, 4, 0, 2});
  ag::ExtremumResult r = ag::max(Variable(m), 1);
  EXPECT_EQ(r.values.value().to_vector(), (std::vector<float>{7, 4}));
  EXPECT_EQ(r.indices, (std::vector<int64_t>{1, 0}));
  // The whole gradient goes to the first index of the maximum.
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return ag::max(v, 1).values; }, m),
            (std::vector<float>{0, 1, 0, 1, 0, 0}));
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return ag::min(v, 0, true).values; }, m),
            (std::vector<float>{1, 0, 0, 0, 1, 1}));
}

TEST(LibraryGradCheck, IndexSelectAddsRepeatedRows) {
  EXPECT_GRADCHECK([](const Vars& v) { return ag::index_select(v[0], 0, {2, 0, 2}); }, {randn({3, 2}, 6)});
  EXPECT_GRADCHECK([](const Vars& v) { return ag::index_select(v[0], -1, {1, 1, 0}); }, {randn({2, 2, 3}, 7)});
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return ag::index_select(v, 0, {2, 0, 2}); }, Tensor::zeros({3, 2})),
            (std::vector<float>{1, 1, 0, 0, 2, 2}));
}

TEST(LibraryGradCheck, PermuteAndSoftmaxOverAnyAxis) {
  const Tensor x = randn({2, 3, 4}, 8);
  EXPECT_GRADCHECK([](const Vars& v) { return ag::permute(v[0], {2, 0, 1}); }, {x});
  EXPECT_GRADCHECK([](const Vars& v) { return ag::permute(v[0], {1, 2, 0}); }, {x});
  for (int dim : {0, 1, 2, -2}) {
    auto rs = ag::gradcheck([=](const Vars& v) { return ag::softmax(v[0], dim); }, {x});
    EXPECT_TRUE(rs.ok) << "softmax dim " << dim << ": " << rs.message;
    auto rl = ag::gradcheck([=](const Vars& v) { return ag::log_softmax(v[0], dim); }, {x});
    EXPECT_TRUE(rl.ok) << "log_softmax dim " << dim << ": " << rl.message;
    EXPECT_TRUE(T::allclose(ag::softmax(Variable(x), dim).value(), T::softmax(x, dim)));
  }
  // The gradient of sum(softmax) is zero: every slice sums to one whatever x is.
  for (float g : grad_of_sum([](const Variable& v) { return ag::softmax(v, 0); }, x)) EXPECT_NEAR(g, 0.0f, 1e-6f);
}

TEST(LibraryGradCheck, BroadcastMatmulEveryTransposeAndRank) {
  const std::vector<std::pair<Shape, Shape>> shapes{{{2, 1, 3, 4}, {3, 4, 2}},
                                                    {{3, 4}, {2, 2, 4, 5}},
                                                    {{2, 2, 3, 4}, {4, 2}},
                                                    {{2, 3, 4}, {2, 4, 2}}};
  uint64_t seed = 20;
  for (const auto& [sa, sb] : shapes)
    for (int ta = 0; ta < 2; ++ta)
      for (int tb = 0; tb < 2; ++tb) {
        // Stored shapes: the last two dimensions swapped where the operand is used transposed.
        Shape a = sa, b = sb;
        if (ta) std::swap(a[a.size() - 1], a[a.size() - 2]);
        if (tb) std::swap(b[b.size() - 1], b[b.size() - 2]);
        const auto r = ag::gradcheck(
            [ta, tb](const Vars& v) { return ag::broadcast_matmul(v[0], v[1], ta != 0, tb != 0); },
            {randn(a, seed), randn(b, seed + 1)});
        seed += 2;
        EXPECT_TRUE(r.ok) << T::shape_string(a) << (ta ? "^T" : "") << " x " << T::shape_string(b) << (tb ? "^T" : "")
                          << ": " << r.message;
      }
}

TEST(LibraryGradCheck, SliceWithNegativeEnds) {
  EXPECT_GRADCHECK([](const Vars& v) { return ag::slice(v[0], 1, -3, -1); }, {randn({2, 4}, 30)});
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return ag::slice(v, 0, -2, 3); }, Tensor::zeros({3})),
            (std::vector<float>{0, 1, 1}));
}

TEST(LibraryGradCheck, ScalarOperators) {
  EXPECT_GRADCHECK([](const Vars& v) { return (v[0] * 0.5f + 1.0f) * (2.0f - v[0]) / 3.0f + 0.25f * v[0] - 1.0f; },
                   {randn({2, 3}, 31)});
  EXPECT_GRADCHECK([](const Vars& v) { return 2.0f / v[0]; }, {away_from_zero({4}, 32, 0.5f)});
  // d/dx (x * 0.5 + 1) = 0.5, d/dx (1 - x) = -1, d/dx (1 / x) = -1 / x^2.
  const Tensor x = Tensor::from_vector({2}, {1, 2});
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return v * 0.5f + 1.0f; }, x), (std::vector<float>{0.5f, 0.5f}));
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return 1.0f - v; }, x), (std::vector<float>{-1, -1}));
  EXPECT_EQ(grad_of_sum([](const Variable& v) { return 1.0f / v; }, x), (std::vector<float>{-1, -0.25f}));
  EXPECT_EQ((Variable(x) / 2.0f).value().to_vector(), (std::vector<float>{0.5f, 1}));
}

TEST(RetainGraph, ASecondBackwardWorksWhenAsked) {
  Variable x(Tensor::from_vector({2}, {1, 2}), true);
  Variable y = ag::exp(x);  // an intermediate both losses share
  Variable loss = ag::sum_all(ag::mul(y, y));
  loss.backward({.retain_graph = true});
  const std::vector<float> once = x.grad().to_vector();  // 2 e^(2x)
  EXPECT_NEAR(once[0], 2.0f * std::exp(2.0f), 1e-4f);
  loss.backward({.retain_graph = true});  // adds the same gradient again
  EXPECT_NEAR(x.grad().to_vector()[0], 2.0f * once[0], 1e-4f);
  // Another loss through the kept intermediate (retained too: y's node is shared), then a last
  // backward without retaining.
  x.zero_grad();
  ag::sum_all(y).backward({.retain_graph = true});
  EXPECT_NEAR(x.grad().to_vector()[1], std::exp(2.0f), 1e-4f);
  x.zero_grad();
  loss.backward();
  EXPECT_NEAR(x.grad().to_vector()[0], once[0], 1e-4f);
  const std::string m = error_message<std::logic_error>([&] { loss.backward(); });
  EXPECT_TRUE(contains(m, "already freed") && contains(m, "retain_graph")) << m;
}

TEST(RetainGraph, WithoutItASecondBackwardIsRefused) {
  Variable x(Tensor::from_vector({2}, {1, 2}), true);
  Variable y = ag::mul(x, x);
  Variable loss = ag::sum_all(y);
  loss.backward(Tensor::scalar(1.0f), {});
  std::string m = error_message<std::logic_error>([&] { loss.backward(); });
  EXPECT_TRUE(contains(m, "retain_graph")) << m;
  // Through an intermediate the first backward freed.
  m = error_message<std::logic_error>([&] { ag::sum_all(ag::mul_scalar(y, 2.0f)).backward(); });
  EXPECT_TRUE(contains(m, "already freed") && contains(m, "retain_graph")) << m;
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{2, 4}));
}

TEST(VariableItemAndPrinting, OneElementAndReadable) {
  EXPECT_EQ(ag::sum_all(Variable(Tensor::from_vector({2}, {1, 2}))).item(), 3.0f);
  EXPECT_THROW((void)Variable(Tensor::zeros({2})).item(), T::ShapeError);
  EXPECT_THROW((void)Variable().item(), T::ShapeError);
  std::ostringstream os;
  os << Variable(Tensor::from_vector({2}, {1, 2}), true) << "; " << Variable(Tensor::scalar(3)) << "; " << Variable();
  EXPECT_EQ(os.str(), "Variable(requires_grad) Tensor[2] {1, 2}; Variable Tensor[] 3; Variable(undefined)");
}

}  // namespace
