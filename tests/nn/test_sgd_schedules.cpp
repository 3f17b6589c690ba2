// SGD (plain, momentum, Nesterov, weight decay) against hand-computed steps, parameter groups in
// SGD and Adam, and the learning-rate schedules driving them.
#include "nn/lr_schedule.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "autograd/functions.h"
#include "nn/optim.h"
#include "nn/sgd.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::contains;
using grevit::test::error_message;

namespace ag = grevit::autograd;
namespace nn = grevit::nn;
using ag::Variable;
using grevit::tensor::Tensor;

// One step of loss = sum(p^2) (gradient 2p).
void step_square(nn::Optimizer& opt, const Variable& p) {
  opt.zero_grad();
  ag::sum_all(ag::mul(p, p)).backward();
  opt.step();
}

float value(const Variable& p) { return p.value().data()[0]; }

TEST(SGD, PlainStepIsLrTimesGradient) {
  Variable p(Tensor::from_vector({1}, {1}), true);
  nn::SGD opt({p}, {.lr = 0.1f});
  step_square(opt, p);
  EXPECT_FLOAT_EQ(value(p), 0.8f);
  step_square(opt, p);
  EXPECT_FLOAT_EQ(value(p), 0.64f);
}

TEST(SGD, MomentumByHand) {
  // b1 = 2, p = 1 - 0.2 = 0.8; g = 1.6, b2 = 0.9 * 2 + 1.6 = 3.4, p = 0.8 - 0.34 = 0.46.
  Variable p(Tensor::from_vector({1}, {1}), true);
  nn::SGD opt({p}, {.lr = 0.1f, .momentum = 0.9f});
  step_square(opt, p);
  EXPECT_FLOAT_EQ(value(p), 0.8f);
  step_square(opt, p);
  EXPECT_NEAR(value(p), 0.46f, 1e-6f);
  ASSERT_EQ(opt.state().size(), 1u);
  EXPECT_NEAR(opt.state()[0].second.data()[0], 3.4f, 1e-6f);
}

TEST(SGD, NesterovByHand) {
  // b1 = 2, d = 2 + 0.9 * 2 = 3.8, p = 0.62; g = 1.24, b2 = 3.04, d = 1.24 + 2.736 = 3.976, p = 0.2224.
  Variable p(Tensor::from_vector({1}, {1}), true);
  nn::SGD opt({p}, {.lr = 0.1f, .momentum = 0.9f, .nesterov = true});
  step_square(opt, p);
  EXPECT_NEAR(value(p), 0.62f, 1e-6f);
  step_square(opt, p);
  EXPECT_NEAR(value(p), 0.2224f, 1e-6f);
  EXPECT_THROW(nn::SGD({p}, {.lr = 0.1f, .nesterov = true}), std::invalid_argument);  // no momentum
}

TEST(SGD, WeightDecayAndDampening) {
  Variable p(Tensor::from_vector({1}, {1}), true);
  nn::SGD opt({p}, {.lr = 0.1f, .weight_decay = 0.5f});
  p.set_grad(Tensor::zeros({1}));
  opt.step();  // d = 0 + 0.5 * 1
  EXPECT_FLOAT_EQ(value(p), 0.95f);
  // Dampening scales the new gradient into the buffer from the second step on.
  Variable q(Tensor::from_vector({1}, {0}), true);
  nn::SGD damped({q}, {.lr = 1.0f, .momentum = 0.5f, .dampening = 0.5f});
  q.set_grad(Tensor::ones({1}));
  damped.step();  // b = 1, q = -1
  q.set_grad(Tensor::ones({1}));
  damped.step();  // b = 0.5 + 0.5 = 1, q = -2
  EXPECT_FLOAT_EQ(value(q), -2.0f);
}

TEST(SGD, StateRoundTripsAndRefusesStrangers) {
  Variable p(Tensor::from_vector({2}, {1, 2}), true);
  nn::SGD a({p}, {.lr = 0.1f, .momentum = 0.9f});
  step_square(a, p);
  std::map<std::string, Tensor> saved;
  for (const auto& [name, t] : a.state()) saved[name] = t.clone();
  Variable p2(p.value().clone(), true);
  nn::SGD b({p2}, {.lr = 0.1f, .momentum = 0.9f});
  b.load_state(saved, "ckpt");
  step_square(a, p);
  step_square(b, p2);
  EXPECT_EQ(p.value().to_vector(), p2.value().to_vector());
  std::string m = error_message<std::runtime_error>([&] { b.load_state({{"momentum.1", Tensor::zeros({2})}}, "ckpt"); });
  EXPECT_TRUE(contains(m, "ckpt") && contains(m, "momentum.1")) << m;
  m = error_message<std::runtime_error>([&] { b.load_state({{"momentum.0", Tensor::zeros({3})}}, "ckpt"); });
  EXPECT_TRUE(contains(m, "shape")) << m;
}

TEST(ParamGroups, SGDStepsEachGroupWithItsRateAndDecay) {
  Variable a(Tensor::from_vector({1}, {1}), true), b(Tensor::from_vector({1}, {1}), true);
  nn::SGD opt({{{a}}, {{b}, 0.01f, 0.0f}}, {.lr = 0.1f, .weight_decay = 0.5f});
  EXPECT_EQ(opt.group_count(), 2u);
  EXPECT_FLOAT_EQ(opt.group_lr(0), 0.1f);
  EXPECT_FLOAT_EQ(opt.group_lr(1), 0.01f);
  a.set_grad(Tensor::ones({1}));
  b.set_grad(Tensor::ones({1}));
  opt.step();
  EXPECT_FLOAT_EQ(value(a), 1.0f - 0.1f * 1.5f);  // the options' rate and decay
  EXPECT_FLOAT_EQ(value(b), 1.0f - 0.01f);        // its own rate, no decay
  const std::string m = error_message<std::invalid_argument>([&] { nn::SGD(std::vector<nn::ParamGroup>{{{a}}, {{a}}}, {}); });
  EXPECT_TRUE(contains(m, "same Variable")) << m;
  EXPECT_THROW(opt.group_lr(2), std::out_of_range);
}

TEST(ParamGroups, AdamFirstStepMovesEachGroupByItsRate) {
  Variable a(Tensor::from_vector({1}, {1}), true), b(Tensor::from_vector({1}, {1}), true);
  nn::Adam opt({{{a}}, {{b}, 0.01f}}, {.lr = 0.1f});
  a.set_grad(Tensor::ones({1}));
  b.set_grad(Tensor::ones({1}));
  opt.step();  // Adam's first step moves each weight by its rate
  EXPECT_NEAR(value(a), 0.9f, 1e-6f);
  EXPECT_NEAR(value(b), 0.99f, 1e-6f);
  // A plain parameter list is one group whose rate is options().lr, read at each step.
  Variable c(Tensor::from_vector({1}, {1}), true);
  nn::Adam plain({c}, {.lr = 0.1f});
  EXPECT_EQ(plain.group_count(), 1u);
  plain.options().lr = 0.2f;
  EXPECT_FLOAT_EQ(plain.group_lr(0), 0.2f);
  step_square(plain, c);
  EXPECT_NEAR(value(c), 0.8f, 1e-6f);
}

TEST(Schedules, FactorsByHand) {
  const nn::LrSchedule step = nn::step_decay(2, 0.5f);
  EXPECT_EQ((std::vector<float>{step(0), step(1), step(2), step(3), step(4)}),
            (std::vector<float>{1, 1, 0.5f, 0.5f, 0.25f}));
  const nn::LrSchedule cosine = nn::cosine_decay(4);
  EXPECT_NEAR(cosine(0), 1.0f, 1e-7f);
  EXPECT_NEAR(cosine(1), 0.5f * (1.0f + std::cos(3.14159265f / 4.0f)), 1e-6f);
  EXPECT_NEAR(cosine(2), 0.5f, 1e-6f);
  EXPECT_NEAR(cosine(4), 0.0f, 1e-7f);
  EXPECT_NEAR(cosine(9), 0.0f, 1e-7f);
  EXPECT_NEAR(nn::cosine_decay(4, 0.1f)(2), 0.55f, 1e-6f);
  const nn::LrSchedule warm = nn::linear_warmup(4);
  EXPECT_EQ((std::vector<float>{warm(0), warm(1), warm(2), warm(3), warm(4), warm(100)}),
            (std::vector<float>{0.25f, 0.5f, 0.75f, 1, 1, 1}));
  const nn::LrSchedule warm_cos = nn::linear_warmup(2, nn::cosine_decay(4));
  EXPECT_NEAR(warm_cos(0), 0.5f, 1e-7f);
  EXPECT_NEAR(warm_cos(2), 1.0f, 1e-7f);
  EXPECT_NEAR(warm_cos(4), 0.5f, 1e-6f);
  EXPECT_THROW(nn::step_decay(0, 0.5f), std::invalid_argument);
  EXPECT_THROW(nn::cosine_decay(0), std::invalid_argument);
}

TEST(Schedules, SchedulerDrivesEveryGroupFromItsBase) {
  Variable a(Tensor::from_vector({1}, {1}), true), b(Tensor::from_vector({1}, {1}), true);
  nn::Adam opt({{{a}}, {{b}, 0.01f}}, {.lr = 0.1f});
  nn::LrScheduler sched(opt, nn::linear_warmup(2, nn::step_decay(1, 0.5f)));
  EXPECT_FLOAT_EQ(opt.group_lr(0), 0.05f);  // step 0 of the warmup: half the base
  EXPECT_FLOAT_EQ(opt.group_lr(1), 0.005f);
  a.set_grad(Tensor::ones({1}));
  opt.step();
  EXPECT_NEAR(value(a), 1.0f - 0.05f, 1e-6f);  // Adam's first step moves by the scheduled rate
  sched.step();
  EXPECT_FLOAT_EQ(opt.group_lr(0), 0.1f);
  sched.step();  // warmup over: step_decay(0)
  EXPECT_FLOAT_EQ(opt.group_lr(1), 0.01f);
  sched.step();
  EXPECT_FLOAT_EQ(opt.group_lr(0), 0.05f);
  EXPECT_FLOAT_EQ(opt.group_lr(1), 0.005f);
  EXPECT_EQ(sched.steps(), 3);
  // SGD through the same interface.
  Variable c(Tensor::from_vector({1}, {1}), true);
  nn::SGD sgd({c}, {.lr = 1.0f});
  nn::LrScheduler cos(sgd, nn::cosine_decay(2));
  cos.step();
  c.set_grad(Tensor::ones({1}));
  sgd.step();
  EXPECT_NEAR(value(c), 0.5f, 1e-6f);
}

}  // namespace
