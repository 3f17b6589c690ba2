// Training safety: an optimiser step between a forward and its backward is refused, a module
// registered twice is stepped once, duplicate names are refused at registration, and undefined
// Variables give errors naming where they were met.
#include <gtest/gtest.h>

#include <cmath>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "autograd/functions.h"
#include "nn/layers.h"
#include "nn/optim.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::error_message;
using grevit::test::contains;

namespace ag = grevit::autograd;
namespace nn = grevit::nn;
using grevit::autograd::Variable;
using grevit::tensor::Rng;
using grevit::tensor::Tensor;

class TwoLayers : public nn::Module {
 public:
  explicit TwoLayers(Rng& rng) {
    first = register_module("first", std::make_shared<nn::Linear>(2, 3, rng));
    second = register_module("second", std::make_shared<nn::Linear>(3, 1, rng));
  }
  Variable loss(const std::vector<float>& x) const {
    return ag::sum_all(second->forward(ag::tanh(first->forward(Variable(Tensor::from_vector({1, 2}, x))))));
  }
  std::shared_ptr<nn::Linear> first, second;
};

TEST(InPlaceTraining, AStepBetweenAForwardAndItsBackwardIsRefused) {
  // The loop: two forwards, then la.backward(); opt.step(); lb.backward(). lb's graph
  // saved the weights before the step; its backward would mix old activations with new weights.
  Rng rng(3);
  TwoLayers model(rng);
  nn::Adam opt(model.parameters(), {});
  Variable la = model.loss({1.0f, -0.5f}), lb = model.loss({0.3f, 0.8f});
  la.backward();
  opt.step();
  const std::string m = error_message<std::logic_error>([&] { lb.backward(); });
  EXPECT_TRUE(contains(m, "linear")) << m;
  EXPECT_TRUE(contains(m, "modified by an in-place")) << m;
}

TEST(InPlaceTraining, BackwardThenStepKeepsWorking) {
  Rng rng(4);
  TwoLayers model(rng);
  nn::Adam opt(model.parameters(), {0.05f});
  auto objective = [&] {
    Variable y = model.loss({1.0f, -0.5f});
    return ag::mul(y, y);
  };
  const float first = objective().value().item();
  for (int i = 0; i < 20; ++i) {
    opt.zero_grad();
    objective().backward();
    opt.step();
  }
  EXPECT_LT(objective().value().item(), 0.1f * first);
}

TEST(InPlaceTraining, LoadStateBetweenAForwardAndItsBackwardIsRefused) {
  Rng rng(5);
  nn::Linear lin(2, 2, rng);
  Variable x(Tensor::ones({1, 2}), true);  // so x's gradient reads the weight
  Variable loss = ag::sum_all(lin.forward(x));
  std::map<std::string, Tensor> values{{"weight", Tensor::zeros({2, 2})}, {"bias", Tensor::zeros({2})}};
  lin.load_state(values, "test");
  EXPECT_TRUE(contains(error_message<std::logic_error>([&] { loss.backward(); }), "linear"));
}

class SharedTwice : public nn::Module {
 public:
  explicit SharedTwice(Rng& rng) {
    shared = std::make_shared<nn::Linear>(2, 2, rng);
    register_module("a", shared);
    register_module("b", shared);
  }
  std::shared_ptr<nn::Linear> shared;
};

TEST(SharedModule, ParametersAreListedOnceAndSteppedOnce) {
  Rng rng(6);
  SharedTwice m(rng);
  const auto named = m.named_parameters();
  ASSERT_EQ(named.size(), 2u);
  EXPECT_EQ(named[0].first, "a.weight");
  EXPECT_EQ(named[1].first, "a.bias");
  EXPECT_EQ(m.parameters().size(), 2u);
  EXPECT_EQ(m.parameter_count(), 6);
  EXPECT_EQ(m.state().size(), 2u);

  const Tensor before = m.shared->weight().value().clone();
  nn::Adam opt(m.parameters(), {0.1f});
  ag::sum_all(m.shared->forward(Variable(Tensor::ones({1, 2})))).backward();
  opt.step();
  // Adam's first step moves every weight by lr against its gradient's sign: once, not twice.
  const std::vector<float> b = before.to_vector(), a = m.shared->weight().value().to_vector();
  for (size_t i = 0; i < a.size(); ++i) EXPECT_NEAR(b[i] - a[i], 0.1f, 1e-5f) << i;
}

class Registers : public nn::Module {
 public:
  using nn::Module::register_module;
  using nn::Module::register_parameter;
};

TEST(Registration, DuplicateNamesAreRefusedNamingTheName) {
  Rng rng(7);
  Registers m;
  m.register_module("layer", std::make_shared<nn::Linear>(2, 2, rng));
  std::string msg = error_message<std::invalid_argument>(
      [&] { m.register_module("layer", std::make_shared<nn::Linear>(2, 2, rng)); });
  EXPECT_TRUE(contains(msg, "register_module") && contains(msg, "'layer'")) << msg;

  m.register_parameter("scale", Tensor::ones({1}));
  msg = error_message<std::invalid_argument>([&] { m.register_parameter("scale", Tensor::ones({1})); });
  EXPECT_TRUE(contains(msg, "register_parameter") && contains(msg, "'scale'")) << msg;
  // One name space for parameters and children, as the saved names would otherwise mislead.
  msg = error_message<std::invalid_argument>([&] { m.register_module("scale", std::make_shared<nn::Linear>(2, 2, rng)); });
  EXPECT_TRUE(contains(msg, "'scale'")) << msg;
  msg = error_message<std::invalid_argument>([&] { m.register_parameter("layer", Tensor::ones({1})); });
  EXPECT_TRUE(contains(msg, "'layer'")) << msg;
  EXPECT_EQ(m.named_parameters().size(), 3u);
}

TEST(Registration, MalformedRegistrationsAreRefused) {
  Rng rng(8);
  Registers m;
  EXPECT_TRUE(contains(error_message<std::invalid_argument>([&] { m.register_module("x", std::shared_ptr<nn::Linear>()); }),
                       "null"));
  EXPECT_TRUE(contains(error_message<std::invalid_argument>([&] { m.register_parameter("w", Tensor()); }), "undefined"));
  EXPECT_TRUE(contains(error_message<std::invalid_argument>([&] { m.register_parameter("", Tensor::ones({1})); }), "empty"));
  EXPECT_TRUE(contains(error_message<std::invalid_argument>(
                           [&] { m.register_module("a.b", std::make_shared<nn::Linear>(2, 2, rng)); }),
                       "'a.b'"));
}

TEST(Undefined, LinearWithoutBiasHasAnUndefinedBiasThatThrows) {
  Rng rng(9);
  nn::Linear lin(2, 2, rng, false);
  EXPECT_FALSE(lin.bias().defined());
  const std::string m = error_message<std::invalid_argument>([&] { (void)lin.bias().shape(); });
  EXPECT_TRUE(contains(m, "shape()") && contains(m, "undefined")) << m;
}

TEST(Undefined, OptimisersRefuseUndefinedAndRepeatedParameters) {
  std::string m = error_message<std::invalid_argument>([] { nn::Adam({Variable()}, {}); });
  EXPECT_TRUE(contains(m, "Adam") && contains(m, "parameter 0") && contains(m, "undefined")) << m;
  Variable w(Tensor::ones({2}), true);
  m = error_message<std::invalid_argument>([&] { nn::Adam({w, w}, {}); });
  EXPECT_TRUE(contains(m, "Adam") && contains(m, "parameter 1") && contains(m, "parameter 0")) << m;
  m = error_message<std::invalid_argument>([&] { nn::clip_grad_norm({w, Variable()}, 1.0f); });
  EXPECT_TRUE(contains(m, "clip_grad_norm") && contains(m, "parameter 1")) << m;
}

}  // namespace
