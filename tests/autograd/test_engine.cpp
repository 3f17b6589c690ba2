// The backward engine: fan-out accumulation, freed graphs, grad mode, leaf gradient buffers,
// error messages.
#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "tensor/ops.h"
#include "tensor/random.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::error_message;

namespace ag = grevit::autograd;
namespace T = grevit::tensor;
using ag::Variable;
using T::Shape;
using T::Tensor;

TEST(Engine, VariableBasics) {
  Variable u;
  EXPECT_FALSE(u.defined());
  EXPECT_FALSE(u.requires_grad());
  Variable x(Tensor::from_vector({2}, {1, 2}), true);
  EXPECT_TRUE(x.defined());
  EXPECT_TRUE(x.requires_grad());
  EXPECT_TRUE(x.is_leaf());
  EXPECT_FALSE(x.has_grad());
  EXPECT_EQ(x.shape(), (Shape{2}));
  EXPECT_EQ(x.dim(0), 2);
  Variable y = ag::mul_scalar(x, 2.0f);
  EXPECT_FALSE(y.is_leaf());
  EXPECT_TRUE(y.requires_grad());
  EXPECT_EQ(y.value().to_vector(), (std::vector<float>{2, 4}));
  // A constant input: no graph.
  Variable c(Tensor::from_vector({2}, {1, 2}), false);
  Variable z = ag::mul_scalar(c, 2.0f);
  EXPECT_FALSE(z.requires_grad());
  EXPECT_TRUE(z.is_leaf());
  // detach cuts the graph but shares the value.
  Variable d = y.detach();
  EXPECT_FALSE(d.requires_grad());
  EXPECT_TRUE(d.is_leaf());
  EXPECT_TRUE(d.value().shares_storage_with(y.value()));
}

TEST(Engine, HandComputedGradients) {
  // L = sum(a * b + a / b): dL/da = b + 1/b, dL/db = a - a/b^2.
  Variable a(Tensor::from_vector({2}, {1, 2}), true), b(Tensor::from_vector({2}, {4, -2}), true);
  ag::sum_all(a * b + a / b).backward();
  EXPECT_FLOAT_EQ(a.grad().data()[0], 4.25f);
  EXPECT_FLOAT_EQ(a.grad().data()[1], -2.5f);
  EXPECT_FLOAT_EQ(b.grad().data()[0], 1.0f - 1.0f / 16.0f);
  EXPECT_FLOAT_EQ(b.grad().data()[1], 2.0f - 0.5f);
  // Broadcast: a [2,3] + bias [3]: the bias gradient sums over rows.
  Variable x(Tensor::zeros({2, 3}), true), bias(Tensor::zeros({3}), true);
  ag::sum_all(ag::mul(ag::add(x, bias), Variable(Tensor::from_vector({2, 3}, {1, 2, 3, 4, 5, 6})))).backward();
  EXPECT_EQ(bias.grad().to_vector(), (std::vector<float>{5, 7, 9}));
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{1, 2, 3, 4, 5, 6}));
}

TEST(Engine, FanOutAccumulates) {
  // y = x*x + x uses x three times: dy/dx = 2x + 1.
  Variable x(Tensor::from_vector({3}, {-1, 0.5f, 3}), true);
  ag::sum_all(x * x + x).backward();
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{-1, 2, 7}));
  // Fan-out through an intermediate: h = 2x used twice, L = sum(h*h) -> dL/dx = 8x.
  Variable z(Tensor::from_vector({2}, {1, -2}), true);
  Variable h = ag::mul_scalar(z, 2.0f);
  ag::sum_all(h * h).backward();
  EXPECT_EQ(z.grad().to_vector(), (std::vector<float>{8, -16}));
  // A diamond: a -> (b, c) -> d.
  Variable a(Tensor::from_vector({1}, {2}), true);
  Variable b1 = ag::exp(a), c1 = ag::mul_scalar(a, 3.0f);
  ag::sum_all(b1 * c1).backward();  // d/da (3a e^a) = 3e^a (1 + a)
  EXPECT_NEAR(a.grad().item(), 3.0f * std::exp(2.0f) * 3.0f, 1e-4f);
}

TEST(Engine, SecondBackwardThroughAFreedGraphThrows) {
  Variable x(Tensor::from_vector({2}, {1, 2}), true);
  Variable loss = ag::sum_all(ag::mul(x, x));
  loss.backward();
  const std::string m = error_message<std::logic_error>([&] { loss.backward(); });
  EXPECT_NE(m.find("already freed"), std::string::npos) << m;
  // The first backward's gradient stays as it was.
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{2, 4}));
}

TEST(Engine, BackwardThroughAFreedIntermediateThrows) {
  // h's graph is freed by the first backward; a later result built on h must not silently treat
  // h as a leaf (x would get no gradient without an error).
  Variable x(Tensor::from_vector({2}, {1, 2}), true);
  Variable h = ag::mul_scalar(x, 3.0f);
  Variable other = ag::sum_all(ag::exp(h));  // built before the first backward
  ag::sum_all(h).backward();
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{3, 3}));
  const std::string m = error_message<std::logic_error>([&] { other.backward(); });
  EXPECT_NE(m.find("freed"), std::string::npos) << m;
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{3, 3}));
}

TEST(Engine, NoGradGuardRecordsNothing) {
  Variable x(Tensor::from_vector({2}, {1, 2}), true);
  EXPECT_TRUE(ag::grad_enabled());
  {
    ag::NoGradGuard guard;
    EXPECT_FALSE(ag::grad_enabled());
    Variable y = ag::exp(ag::mul(x, x));
    EXPECT_FALSE(y.requires_grad());
    EXPECT_TRUE(y.is_leaf());
    EXPECT_EQ(y.node(), nullptr);
    EXPECT_NEAR(y.value().data()[1], std::exp(4.0f), 1e-4f);
    EXPECT_THROW(ag::sum_all(y).backward(), std::logic_error);
    {
      ag::NoGradGuard nested;
      EXPECT_FALSE(ag::grad_enabled());
    }
    EXPECT_FALSE(ag::grad_enabled());  // the nested guard restores "off"
  }
  EXPECT_TRUE(ag::grad_enabled());
  EXPECT_TRUE(ag::mul(x, x).requires_grad());
}

TEST(Engine, LeafGradientsAccumulateAcrossBackwards) {
  Variable x(Tensor::from_vector({2}, {1, 2}), true);
  ag::sum_all(ag::mul_scalar(x, 3.0f)).backward();
  ag::sum_all(ag::mul(x, x)).backward();
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{3 + 2, 3 + 4}));
  x.zero_grad();
  EXPECT_FALSE(x.has_grad());
  ag::sum_all(x).backward();
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{1, 1}));
}

TEST(Engine, BackwardFromALeafAccumulatesIntoAPrivateBuffer) {
  Variable x(Tensor::from_vector({2}, {1, 2}), true);
  Tensor seed = Tensor::from_vector({2}, {1, 10});
  x.backward(seed);
  EXPECT_FALSE(x.grad().shares_storage_with(seed));
  x.backward(seed);
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{2, 20}));
  seed.data()[0] = 100.0f;
  EXPECT_EQ(x.grad().data()[0], 2.0f);
}

TEST(Engine, LeafGradientBuffersArePrivate) {
  // add's backward hands the same tensor to both inputs; the leaves must not share it.
  Variable a(Tensor::from_vector({2}, {1, 2}), true), b(Tensor::from_vector({2}, {3, 4}), true);
  Variable y = ag::add(a, b);
  Tensor seed = Tensor::from_vector({2}, {1, 1});
  y.backward(seed);
  EXPECT_FALSE(a.grad().shares_storage_with(b.grad()));
  EXPECT_FALSE(a.grad().shares_storage_with(seed));
  a.mutable_grad().data()[0] *= 5.0f;  // as an optimiser or clipping would
  EXPECT_EQ(b.grad().to_vector(), (std::vector<float>{1, 1}));
  EXPECT_EQ(seed.to_vector(), (std::vector<float>{1, 1}));
  EXPECT_EQ(a.grad().to_vector(), (std::vector<float>{5, 1}));
  // reshape's backward is a view of the incoming gradient: still private at the leaf.
  Variable c(Tensor::from_vector({2, 2}, {1, 2, 3, 4}), true);
  Tensor seed2 = Tensor::ones({4});
  ag::reshape(c, {4}).backward(seed2);
  EXPECT_FALSE(c.grad().shares_storage_with(seed2));
}

TEST(Engine, BackwardOnANonScalarNeedsAGradient) {
  Variable x(Tensor::from_vector({2, 2}, {1, 2, 3, 4}), true);
  Variable y = ag::mul_scalar(x, 2.0f);
  const std::string m = error_message<T::ShapeError>([&] { y.backward(); });
  EXPECT_NE(m.find("one-element"), std::string::npos) << m;
  EXPECT_NE(m.find("[2, 2]"), std::string::npos) << m;
  // A gradient of the wrong shape is refused, naming both shapes.
  const std::string m2 = error_message<T::ShapeError>([&] { y.backward(Tensor::ones({4})); });
  EXPECT_NE(m2.find("[4]"), std::string::npos) << m2;
  EXPECT_NE(m2.find("[2, 2]"), std::string::npos) << m2;
  // With a gradient of the right shape it works; a one-element [1,1] result needs none.
  y.backward(Tensor::from_vector({2, 2}, {1, 0, 0, 1}));
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{2, 0, 0, 2}));
  Variable z(Tensor::from_vector({1, 1}, {3}), true);
  ag::mul(z, z).backward();
  EXPECT_EQ(z.grad().item(), 6.0f);
  // Undefined and constant results.
  EXPECT_THROW(Variable().backward(), T::ShapeError);
  const std::string m3 = error_message<std::logic_error>([] { Variable(Tensor::scalar(1.0f), false).backward(); });
  EXPECT_NE(m3.find("requires a gradient"), std::string::npos) << m3;
}

TEST(Engine, WrongGradientShapeFromABackwardIsReported) {
  Variable x(Tensor::zeros({2, 3}), true);
  Variable y = ag::make_result(
      Tensor::zeros({2, 3}), {x}, [](const Tensor&) { return std::vector<Tensor>{Tensor::zeros({3})}; }, "bad_op");
  const std::string m = error_message<std::logic_error>([&] { ag::sum_all(y).backward(); });
  EXPECT_NE(m.find("bad_op"), std::string::npos) << m;
  Variable z = ag::make_result(
      Tensor::zeros({2}), {x}, [](const Tensor&) { return std::vector<Tensor>{}; }, "count_op");
  const std::string m2 = error_message<std::logic_error>([&] { ag::sum_all(z).backward(); });
  EXPECT_NE(m2.find("count_op"), std::string::npos) << m2;
  EXPECT_NE(m2.find("wrong number"), std::string::npos) << m2;
}

TEST(Engine, OnlyInputsThatNeedGradientsGetThem) {
  Variable w(Tensor::from_vector({2}, {1, 2}), true);
  Variable c(Tensor::from_vector({2}, {5, 6}), false);
  ag::sum_all(ag::mul(w, c)).backward();
  EXPECT_EQ(w.grad().to_vector(), (std::vector<float>{5, 6}));
  EXPECT_FALSE(c.has_grad());
}

TEST(Engine, GraphIsReleasedAfterBackward) {
  // Saved tensors are dropped when a node runs: the input value's buffer loses those references.
  Variable x(Tensor::from_vector({3}, {1, 2, 3}), true);
  const long before = x.value().storage_use_count();
  Variable loss = ag::sum_all(ag::mul(ag::exp(x), x));
  EXPECT_GT(x.value().storage_use_count(), before);
  loss.backward();
  EXPECT_EQ(x.value().storage_use_count(), before);
  EXPECT_EQ(loss.node(), nullptr);
}

TEST(Engine, DeepGraphsDoNotOverflowTheStack) {
  Variable x(Tensor::from_vector({1}, {1.0f}), true);
  Variable h = x;
  for (int i = 0; i < 20000; ++i) h = ag::add_scalar(h, 0.0f);
  ag::sum_all(h).backward();
  EXPECT_EQ(x.grad().item(), 1.0f);
}

}  // namespace

namespace {

// gradcheck_parameters accepts a correct parameter gradient and catches a wrong one.
TEST(GradCheckParameters, CatchesAWrongParameterGradient) {
  using namespace grevit;
  tensor::Rng rng(4);
  autograd::Variable w(tensor::randn({3}, rng), true);
  const autograd::Variable x(tensor::randn({3}, rng));
  auto good = [&] { return autograd::mul(w, x); };
  EXPECT_TRUE(autograd::gradcheck_parameters(good, {w}).ok);
  auto bad = [&] {
    tensor::Tensor xv = x.value();
    return autograd::make_result(tensor::mul(w.value(), xv), {w},
                                 [xv](const tensor::Tensor& g) {  // twice the true gradient
                                   return std::vector<tensor::Tensor>{tensor::mul_scalar(tensor::mul(g, xv), 2.0f)};
                                 },
                                 "bad_mul");
  };
  const auto r = autograd::gradcheck_parameters(bad, {w});
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.message.find("variable 0"), std::string::npos) << r.message;
}

}  // namespace
