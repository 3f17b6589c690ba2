// Module: parameter names and counts, train/eval, parameter copies, load_state errors.
#include "nn/module.h"

#include <gtest/gtest.h>

#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "nn/layers.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::error_message;

using grevit::nn::Activation;
using grevit::nn::LayerNorm;
using grevit::nn::Linear;
using grevit::nn::MLP;
using grevit::nn::Module;
using grevit::tensor::Rng;
using grevit::tensor::Shape;
using grevit::tensor::Tensor;

// A module with its own parameter and two nested children.
class Outer : public Module {
 public:
  explicit Outer(Rng& rng) {
    scale = register_parameter("scale", Tensor::full({2}, 0.5f));
    body = register_module("body", std::make_shared<MLP>(std::vector<int64_t>{3, 4, 2}, Activation::ReLU, rng));
    norm = register_module("norm", std::make_shared<LayerNorm>(2));
  }
  grevit::autograd::Variable scale;
  std::shared_ptr<MLP> body;
  std::shared_ptr<LayerNorm> norm;
};

std::vector<std::string> names_of(const Module& m) {
  std::vector<std::string> out;
  for (const auto& [name, v] : m.named_parameters()) out.push_back(name);
  return out;
}

TEST(Module, NamedParametersOfLayers) {
  Rng rng(1);
  Linear lin(3, 2, rng);
  EXPECT_EQ(names_of(lin), (std::vector<std::string>{"weight", "bias"}));
  Linear nobias(3, 2, rng, false);
  EXPECT_EQ(names_of(nobias), (std::vector<std::string>{"weight"}));
  EXPECT_FALSE(nobias.bias().defined());
  MLP mlp({3, 4, 5, 2}, Activation::GELU, rng);
  EXPECT_EQ(names_of(mlp),
            (std::vector<std::string>{"0.weight", "0.bias", "1.weight", "1.bias", "2.weight", "2.bias"}));
  EXPECT_EQ(mlp.named_parameters()[2].second.shape(), (Shape{5, 4}));
  for (const auto& v : mlp.parameters()) EXPECT_TRUE(v.requires_grad());
}

TEST(Module, NestedNamesAndCounts) {
  Rng rng(2);
  Outer m(rng);
  EXPECT_EQ(names_of(m), (std::vector<std::string>{"scale", "body.0.weight", "body.0.bias", "body.1.weight",
                                                   "body.1.bias", "norm.weight", "norm.bias"}));
  EXPECT_EQ(m.parameter_count(), 2 + (3 * 4 + 4) + (4 * 2 + 2) + 2 + 2);
  EXPECT_EQ(m.parameters().size(), 7u);
  // The named parameters are the module's own variables (shared, not copies).
  EXPECT_TRUE(m.named_parameters()[0].second.value().shares_storage_with(m.scale.value()));
  const auto state = m.state();
  ASSERT_EQ(state.size(), 7u);
  EXPECT_EQ(state[0].first, "scale");
  EXPECT_TRUE(state[0].second.shares_storage_with(m.scale.value()));
}

TEST(Module, TrainAndEvalPropagate) {
  Rng rng(3);
  Outer m(rng);
  EXPECT_TRUE(m.is_training());
  EXPECT_TRUE(m.body->is_training());
  m.eval();
  EXPECT_FALSE(m.is_training());
  EXPECT_FALSE(m.body->is_training());
  EXPECT_FALSE(m.norm->is_training());
  m.train();
  EXPECT_TRUE(m.body->is_training());
  EXPECT_TRUE(m.norm->is_training());
  m.body->eval();  // a child alone
  EXPECT_TRUE(m.is_training());
  EXPECT_FALSE(m.body->is_training());
}

TEST(Module, ZeroGradClearsEveryParameter) {
  Rng rng(4);
  Outer m(rng);
  for (auto& v : m.parameters()) v.set_grad(Tensor::ones(v.shape()));
  m.zero_grad();
  for (auto& v : m.parameters()) EXPECT_FALSE(v.has_grad());
}

TEST(Module, CopyParametersFromCopiesValuesNotBuffers) {
  Rng rng1(5), rng2(6);
  MLP a({3, 4, 2}, Activation::Tanh, rng1), b({3, 4, 2}, Activation::Tanh, rng2);
  ASSERT_NE(a.parameters()[0].value().to_vector(), b.parameters()[0].value().to_vector());
  b.copy_parameters_from(a);
  for (size_t i = 0; i < a.parameters().size(); ++i) {
    EXPECT_EQ(b.parameters()[i].value().to_vector(), a.parameters()[i].value().to_vector());
    EXPECT_FALSE(b.parameters()[i].value().shares_storage_with(a.parameters()[i].value()));
  }
  // Later changes to the source do not reach the copy.
  a.parameters()[0].value().data()[0] += 1.0f;
  EXPECT_NE(b.parameters()[0].value().data()[0], a.parameters()[0].value().data()[0]);
}

TEST(Module, PolyakUpdateAveragesValues) {
  Rng rng1(7), rng2(8);
  Linear target(2, 2, rng1), source(2, 2, rng2);
  const std::vector<float> t0 = target.weight().value().to_vector(), s0 = source.weight().value().to_vector();
  const std::vector<float> tb0 = target.bias().value().to_vector(), sb0 = source.bias().value().to_vector();
  target.polyak_update_from(source, 0.25f);
  for (size_t i = 0; i < t0.size(); ++i)
    EXPECT_FLOAT_EQ(target.weight().value().data()[i], 0.75f * t0[i] + 0.25f * s0[i]);
  for (size_t i = 0; i < tb0.size(); ++i)
    EXPECT_FLOAT_EQ(target.bias().value().data()[i], 0.75f * tb0[i] + 0.25f * sb0[i]);
  EXPECT_EQ(source.weight().value().to_vector(), s0);  // the source is untouched
  // tau = 0 keeps the target, tau = 1 copies.
  const std::vector<float> t1 = target.weight().value().to_vector();
  target.polyak_update_from(source, 0.0f);
  EXPECT_EQ(target.weight().value().to_vector(), t1);
  target.polyak_update_from(source, 1.0f);
  EXPECT_EQ(target.weight().value().to_vector(), s0);
}

TEST(Module, CopyBetweenDifferentStructuresThrows) {
  Rng rng(9);
  MLP a({3, 4, 2}, Activation::ReLU, rng), b({3, 5, 2}, Activation::ReLU, rng), c({3, 2}, Activation::ReLU, rng);
  EXPECT_THROW(a.copy_parameters_from(b), std::logic_error);
  EXPECT_THROW(a.polyak_update_from(c, 0.5f), std::logic_error);
  try {
    a.copy_parameters_from(b);
  } catch (const std::logic_error& e) {
    EXPECT_NE(std::string(e.what()).find("0.weight"), std::string::npos) << e.what();
  }
}

TEST(Module, LoadStateCopiesValues) {
  Rng rng(10);
  Linear lin(2, 3, rng);
  std::map<std::string, Tensor> values{{"weight", Tensor::from_vector({3, 2}, {1, 2, 3, 4, 5, 6})},
                                       {"bias", Tensor::from_vector({3}, {7, 8, 9})}};
  const float* before = lin.weight().value().data();
  lin.load_state(values, "test.safetensors");
  EXPECT_EQ(lin.weight().value().to_vector(), (std::vector<float>{1, 2, 3, 4, 5, 6}));
  EXPECT_EQ(lin.bias().value().to_vector(), (std::vector<float>{7, 8, 9}));
  EXPECT_EQ(lin.weight().value().data(), before);  // in place: existing references see the values
  values.at("bias").data()[0] = -1.0f;
  EXPECT_EQ(lin.bias().value().data()[0], 7.0f);  // copied, not shared
}

TEST(Module, LoadStateErrorsNameTheTensorAndTheOrigin) {
  Rng rng(11);
  MLP mlp({2, 3, 1}, Activation::ReLU, rng);
  std::map<std::string, Tensor> good;
  for (const auto& [name, v] : mlp.named_parameters()) good[name] = Tensor::zeros(v.shape());
  const std::vector<float> w0 = mlp.parameters()[0].value().to_vector();

  auto missing = good;
  missing.erase("1.bias");
  std::string m = error_message<std::runtime_error>([&] { mlp.load_state(missing, "ckpt/model.safetensors"); });
  EXPECT_NE(m.find("'1.bias'"), std::string::npos) << m;
  EXPECT_NE(m.find("missing"), std::string::npos) << m;
  EXPECT_NE(m.find("ckpt/model.safetensors"), std::string::npos) << m;

  auto wrong = good;
  wrong["0.weight"] = Tensor::zeros({2, 3});
  m = error_message<std::runtime_error>([&] { mlp.load_state(wrong, "a.safetensors"); });
  EXPECT_NE(m.find("'0.weight'"), std::string::npos) << m;
  EXPECT_NE(m.find("[2, 3]"), std::string::npos) << m;
  EXPECT_NE(m.find("[3, 2]"), std::string::npos) << m;
  EXPECT_NE(m.find("a.safetensors"), std::string::npos) << m;

  auto extra = good;
  extra["2.weight"] = Tensor::zeros({1});
  m = error_message<std::runtime_error>([&] { mlp.load_state(extra, "b.safetensors"); });
  EXPECT_NE(m.find("'2.weight'"), std::string::npos) << m;
  EXPECT_NE(m.find("not a parameter"), std::string::npos) << m;
  EXPECT_NE(m.find("b.safetensors"), std::string::npos) << m;

  // A refused load changes nothing.
  EXPECT_EQ(mlp.parameters()[0].value().to_vector(), w0);
}

}  // namespace
