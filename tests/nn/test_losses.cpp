// The losses of nn/losses.h against hand-computed values and gradients, and gradient checks.
#include "nn/losses.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "tensor/random.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::contains;
using grevit::test::error_message;

namespace ag = grevit::autograd;
namespace nn = grevit::nn;
namespace T = grevit::tensor;
using ag::Variable;
using T::Rng;
using T::Shape;
using T::Tensor;
using Vars = std::vector<Variable>;

// Logits {0, 0, 0} and {1, 2, 3} with targets 0 and 2:
//   row 0: log 3; row 1: 3 + log(1 + e^-1 + e^-2) - 3 = log(1 + e^-1 + e^-2).
const float kRow0 = std::log(3.0f);
const float kRow1 = static_cast<float>(std::log(1.0 + std::exp(-1.0) + std::exp(-2.0)));

Tensor logits() { return Tensor::from_vector({2, 3}, {0, 0, 0, 1, 2, 3}); }

TEST(CrossEntropy, HandComputedReductions) {
  const std::vector<int64_t> targets{0, 2};
  EXPECT_NEAR(nn::cross_entropy(Variable(logits()), targets).item(), (kRow0 + kRow1) / 2.0f, 1e-6f);
  EXPECT_NEAR(nn::cross_entropy(Variable(logits()), targets, {.reduction = nn::Reduction::Sum}).item(), kRow0 + kRow1,
              1e-6f);
  const Variable none = nn::cross_entropy(Variable(logits()), targets, {.reduction = nn::Reduction::None});
  ASSERT_EQ(none.shape(), (Shape{2}));
  EXPECT_NEAR(none.value().data()[0], kRow0, 1e-6f);
  EXPECT_NEAR(none.value().data()[1], kRow1, 1e-6f);
}

TEST(CrossEntropy, GradientIsSoftmaxMinusOneHotOverTheRows) {
  Variable x(logits(), true);
  nn::cross_entropy(x, {0, 2}).backward();
  const std::vector<float> g = x.grad().to_vector();
  const double z = 1.0 + std::exp(-1.0) + std::exp(-2.0);  // row 1's softmax: {e^-2, e^-1, 1} / z
  const std::vector<double> expected{(1.0 / 3 - 1) / 2, 1.0 / 6, 1.0 / 6,
                                     std::exp(-2.0) / z / 2, std::exp(-1.0) / z / 2, (1.0 / z - 1) / 2};
  for (size_t i = 0; i < 6; ++i) EXPECT_NEAR(g[i], expected[i], 1e-6) << i;
}

TEST(CrossEntropy, IgnoreIndexDropsRowsFromSumAndMean) {
  Variable x(logits(), true);
  const nn::ClassLossOptions options{.ignore_index = -100};
  const Variable loss = nn::cross_entropy(x, {0, -100}, options);
  EXPECT_NEAR(loss.item(), kRow0, 1e-6f);  // the mean over the one row kept
  loss.backward();
  for (int i = 3; i < 6; ++i) EXPECT_EQ(x.grad().data()[i], 0.0f);
  EXPECT_NEAR(x.grad().data()[0], 1.0f / 3 - 1, 1e-6f);
  const Variable none = nn::cross_entropy(Variable(logits()), {0, -100},
                                          {.reduction = nn::Reduction::None, .ignore_index = -100});
  EXPECT_EQ(none.value().data()[1], 0.0f);
  // Every row ignored: the mean is refused, the sum is zero.
  const std::string m =
      error_message<std::invalid_argument>([&] { nn::cross_entropy(Variable(logits()), {-100, -100}, options); });
  EXPECT_TRUE(contains(m, "ignore index -100")) << m;
  EXPECT_EQ(nn::cross_entropy(Variable(logits()), {-100, -100}, {.reduction = nn::Reduction::Sum, .ignore_index = -100})
                .item(),
            0.0f);
}

TEST(CrossEntropy, RefusesBadTargets) {
  std::string m = error_message<std::invalid_argument>([] { nn::cross_entropy(Variable(logits()), {0, 3}); });
  EXPECT_TRUE(contains(m, "target 3") && contains(m, "row 1") && contains(m, "[0, 3)")) << m;
  m = error_message<std::invalid_argument>([] { nn::cross_entropy(Variable(logits()), {0}); });
  EXPECT_TRUE(contains(m, "1 targets") && contains(m, "2 rows")) << m;
  EXPECT_THROW(nn::cross_entropy(Variable(logits()), {-1, 0}), std::invalid_argument);
  EXPECT_THROW(nn::cross_entropy(Variable(), {0}), std::invalid_argument);
}

TEST(CrossEntropy, GradChecksOverLeadingDimensions) {
  Rng rng(1);
  const Tensor x = T::randn({2, 3, 4}, rng);  // 6 rows of 4 classes
  const std::vector<int64_t> targets{0, 3, 1, 2, 2, 0};
  for (nn::Reduction r : {nn::Reduction::Mean, nn::Reduction::Sum, nn::Reduction::None}) {
    const auto res = ag::gradcheck(
        [&](const Vars& v) { return nn::cross_entropy(v[0], targets, {.reduction = r, .ignore_index = 2}); }, {x});
    EXPECT_TRUE(res.ok) << static_cast<int>(r) << ": " << res.message;
  }
  EXPECT_EQ(nn::cross_entropy(Variable(x), targets, {.reduction = nn::Reduction::None}).shape(), (Shape{2, 3}));
}

TEST(NllLoss, PicksMinusTheTargetLogProbability) {
  const Tensor log_probs = Tensor::from_vector({2, 2}, {-1, -2, -3, -4});
  EXPECT_FLOAT_EQ(nn::nll_loss(Variable(log_probs), {1, 0}).item(), 2.5f);
  Variable x(log_probs, true);
  nn::nll_loss(x, {1, 0}, {.reduction = nn::Reduction::Sum}).backward();
  EXPECT_EQ(x.grad().to_vector(), (std::vector<float>{0, -1, -1, 0}));
  // cross_entropy is nll_loss of log_softmax.
  EXPECT_NEAR(nn::nll_loss(ag::log_softmax(Variable(logits())), {0, 2}).item(),
              nn::cross_entropy(Variable(logits()), {0, 2}).item(), 1e-7f);
}

TEST(MseLoss, HandComputed) {
  Variable p(Tensor::from_vector({3}, {1, 2, 3}), true);
  const Variable t(Tensor::from_vector({3}, {1, 0, 5}));  // d = {0, 2, -2}
  Variable loss = nn::mse_loss(p, t);
  EXPECT_FLOAT_EQ(loss.item(), 8.0f / 3.0f);
  loss.backward();
  const std::vector<float> g = p.grad().to_vector();  // 2 d / 3
  EXPECT_FLOAT_EQ(g[0], 0.0f);
  EXPECT_FLOAT_EQ(g[1], 4.0f / 3.0f);
  EXPECT_FLOAT_EQ(g[2], -4.0f / 3.0f);
  EXPECT_FLOAT_EQ(nn::mse_loss(p, t, nn::Reduction::Sum).item(), 8.0f);
  EXPECT_EQ(nn::mse_loss(p, t, nn::Reduction::None).value().to_vector(), (std::vector<float>{0, 4, 4}));
  Rng rng(2);
  const auto r = ag::gradcheck([](const Vars& v) { return nn::mse_loss(v[0], v[1]); },
                               {T::randn({2, 3}, rng), T::randn({2, 3}, rng)});
  EXPECT_TRUE(r.ok) << r.message;
  EXPECT_THROW(nn::mse_loss(p, Variable(Tensor::zeros({2}))), T::ShapeError);
}

TEST(HuberLoss, QuadraticInsideLinearOutside) {
  Variable p(Tensor::from_vector({3}, {0.5f, 2, -3}), true);
  const Variable t(Tensor::zeros({3}));
  // delta 1: 0.5 * 0.25, 1 * (2 - 0.5), 1 * (3 - 0.5).
  EXPECT_EQ(nn::huber_loss(p, t, 1.0f, nn::Reduction::None).value().to_vector(),
            (std::vector<float>{0.125f, 1.5f, 2.5f}));
  Variable loss = nn::huber_loss(p, t);
  EXPECT_FLOAT_EQ(loss.item(), 4.125f / 3.0f);
  loss.backward();
  const std::vector<float> g = p.grad().to_vector();  // d inside, delta * sign(d) outside, over 3
  EXPECT_FLOAT_EQ(g[0], 0.5f / 3.0f);
  EXPECT_FLOAT_EQ(g[1], 1.0f / 3.0f);
  EXPECT_FLOAT_EQ(g[2], -1.0f / 3.0f);
  // delta 2: |d| = 2 sits on the threshold, where both pieces give 2.
  EXPECT_FLOAT_EQ(nn::huber_loss(p, t, 2.0f, nn::Reduction::Sum).item(), 0.125f + 2.0f + 4.0f);
  // Away from the kinks the gradient checks, on both sides of the threshold.
  const Tensor pred = Tensor::from_vector({2, 3}, {0.3f, -0.2f, 1.7f, -2.4f, 0.6f, 3.1f});
  const auto r = ag::gradcheck([](const Vars& v) { return nn::huber_loss(v[0], v[1], 1.0f); },
                               {pred, Tensor::from_vector({2, 3}, {0, 0.4f, 0, 0, 0, 0})});
  EXPECT_TRUE(r.ok) << r.message;
  EXPECT_THROW(nn::huber_loss(p, t, 0.0f), std::invalid_argument);
}

}  // namespace
