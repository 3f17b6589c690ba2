// Adam / AdamW steps against hand-computed updates, optimiser state round trip, gradient clipping.
#include "nn/optim.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <memory>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "nn/safetensors.h"

namespace {

namespace nn = grevit::nn;
using grevit::autograd::Variable;
using grevit::tensor::Tensor;

// Adam in double, one parameter vector: the textbook update (PyTorch's formulation).
struct AdamRef {
  std::vector<double> w, m, v;
  int t = 0;
  void step(const std::vector<double>& g, double lr, double b1, double b2, double eps, double wd, bool decoupled) {
    ++t;
    for (size_t j = 0; j < w.size(); ++j) {
      double gj = g[j];
      if (!decoupled) gj += wd * w[j];
      m[j] = b1 * m[j] + (1 - b1) * gj;
      v[j] = b2 * v[j] + (1 - b2) * gj * gj;
      if (decoupled) w[j] -= lr * wd * w[j];
      const double mhat = m[j] / (1 - std::pow(b1, t)), vhat = v[j] / (1 - std::pow(b2, t));
      w[j] -= lr * mhat / (std::sqrt(vhat) + eps);
    }
  }
};

const std::vector<std::vector<double>> kGrads{{0.5, -1.0, 2.0}, {0.1, -0.3, -1.5}, {-0.7, 0.2, 0.05}};

void run_against_reference(nn::AdamOptions opt, bool use_adamw, double tol) {
  Variable p(Tensor::from_vector({3}, {1.0f, -2.0f, 0.5f}), true);
  std::unique_ptr<nn::Adam> adam = use_adamw ? std::make_unique<nn::AdamW>(std::vector<Variable>{p}, opt)
                                             : std::make_unique<nn::Adam>(std::vector<Variable>{p}, opt);
  const bool decoupled = use_adamw || opt.decoupled;
  EXPECT_EQ(adam->options().decoupled, decoupled);
  AdamRef ref{{1.0, -2.0, 0.5}, {0, 0, 0}, {0, 0, 0}};
  for (const auto& g : kGrads) {
    p.set_grad(Tensor::from_vector({3}, {static_cast<float>(g[0]), static_cast<float>(g[1]), static_cast<float>(g[2])}));
    adam->step();
    ref.step(g, opt.lr, opt.beta1, opt.beta2, opt.eps, opt.weight_decay, decoupled);
    for (size_t j = 0; j < 3; ++j) EXPECT_NEAR(p.value().data()[j], ref.w[j], tol) << "step " << ref.t << " j " << j;
  }
  EXPECT_EQ(adam->steps(), 3);
}

TEST(Adam, FirstStepMovesEachWeightByLr) {
  // At t = 1 the bias-corrected update is lr * g / (|g| + eps): a step of lr against the sign.
  Variable p(Tensor::from_vector({3}, {1.0f, -2.0f, 0.5f}), true);
  nn::Adam adam({p}, {.lr = 0.1f});
  p.set_grad(Tensor::from_vector({3}, {0.5f, -1.0f, 2.0f}));
  adam.step();
  EXPECT_NEAR(p.value().data()[0], 0.9f, 1e-6f);
  EXPECT_NEAR(p.value().data()[1], -1.9f, 1e-6f);
  EXPECT_NEAR(p.value().data()[2], 0.4f, 1e-6f);
  // Second step by hand for element 0 (g = 0.1): m = 0.9*0.05 + 0.01 = 0.055, v = 0.999*0.00025 + 0.001*0.01.
  p.set_grad(Tensor::from_vector({3}, {0.1f, -0.3f, -1.5f}));
  adam.step();
  const double m = 0.055, v = 0.999 * 0.00025 + 0.001 * 0.01;
  const double mhat = m / (1 - 0.81), vhat = v / (1 - 0.999 * 0.999);
  EXPECT_NEAR(p.value().data()[0], 0.9 - 0.1 * mhat / (std::sqrt(vhat) + 1e-8), 1e-6);
}

TEST(Adam, ThreeStepsMatchTheReference) {
  run_against_reference({.lr = 0.01f}, false, 1e-6);
  run_against_reference({.lr = 0.05f, .beta1 = 0.8f, .beta2 = 0.99f, .eps = 1e-6f}, false, 1e-6);
}

TEST(Adam, L2WeightDecayIsAddedToTheGradient) {
  run_against_reference({.lr = 0.01f, .weight_decay = 0.1f}, false, 1e-6);
}

TEST(AdamW, DecoupledWeightDecay) {
  run_against_reference({.lr = 0.01f, .weight_decay = 0.1f}, true, 1e-6);
  run_against_reference({.lr = 0.02f, .weight_decay = 0.5f, .decoupled = true}, false, 1e-6);
  // Decoupled and L2 decay differ: with a zero gradient AdamW still shrinks the weight by lr*wd.
  Variable p(Tensor::from_vector({1}, {2.0f}), true);
  nn::AdamW adamw({p}, {.lr = 0.1f, .weight_decay = 0.5f});
  p.set_grad(Tensor::zeros({1}));
  adamw.step();
  EXPECT_NEAR(p.value().item(), 2.0f * (1 - 0.05f), 1e-6f);
}

TEST(Adam, ParametersWithoutGradientsAreUntouched) {
  Variable a(Tensor::from_vector({2}, {1, 2}), true), b(Tensor::from_vector({2}, {3, 4}), true);
  nn::Adam adam({a, b}, {.lr = 0.1f, .weight_decay = 0.1f});
  a.set_grad(Tensor::ones({2}));
  adam.step();
  EXPECT_EQ(b.value().to_vector(), (std::vector<float>{3, 4}));
  EXPECT_NE(a.value().to_vector(), (std::vector<float>{1, 2}));
  adam.zero_grad();
  EXPECT_FALSE(a.has_grad());
}

TEST(Adam, StateRoundTripContinuesIdentically) {
  const std::vector<float> init{1.0f, -2.0f, 0.5f, 3.0f};
  Variable p1(Tensor::from_vector({2, 2}, init), true), q1(Tensor::from_vector({3}, {1, 2, 3}), true);
  nn::Adam a({p1, q1}, {.lr = 0.05f});
  auto grad_at = [](int step, int64_t n) {
    std::vector<float> g;
    for (int64_t i = 0; i < n; ++i) g.push_back(std::sin(static_cast<float>(step * 7 + i)));
    return g;
  };
  for (int s = 0; s < 2; ++s) {
    p1.set_grad(Tensor::from_vector({2, 2}, grad_at(s, 4)));
    q1.set_grad(Tensor::from_vector({3}, grad_at(s + 10, 3)));
    a.step();
  }
  // Save parameters and optimiser state through a safetensors file, load into fresh objects.
  // Under the test scratch folder (one per ctest entry): the forced-ISA runs of this program
  // run beside it and would rename over the same file.
  const std::string path = ::testing::TempDir() + "test_nn_adam_state.safetensors";
  nn::NamedTensors st = a.state();
  st.emplace_back("param.p", p1.value());
  st.emplace_back("param.q", q1.value());
  nn::save_safetensors(path, st);
  nn::SafetensorsFile f = nn::load_safetensors(path);
  std::remove(path.c_str());
  Variable p2(f.tensors.at("param.p").clone(), true), q2(f.tensors.at("param.q").clone(), true);
  f.tensors.erase("param.p");
  f.tensors.erase("param.q");
  nn::Adam b({p2, q2}, {.lr = 0.05f});
  b.load_state(f.tensors, path);
  EXPECT_EQ(b.steps(), 2);
  for (int s = 2; s < 5; ++s) {
    for (auto [p, q] : {std::pair{p1, q1}, std::pair{p2, q2}}) {
      p.set_grad(Tensor::from_vector({2, 2}, grad_at(s, 4)));
      q.set_grad(Tensor::from_vector({3}, grad_at(s + 10, 3)));
    }
    a.step();
    b.step();
    EXPECT_EQ(p1.value().to_vector(), p2.value().to_vector()) << "step " << s;
    EXPECT_EQ(q1.value().to_vector(), q2.value().to_vector()) << "step " << s;
  }
  EXPECT_EQ(a.state().size(), 5u);  // m.0 v.0 m.1 v.1 t
}

TEST(Adam, StepCountSurvivesBeyondFloatPrecision) {
  // The count is stored as two halves, so counts above 2^24 round-trip exactly.
  Variable p(Tensor::zeros({1}), true);
  nn::Adam a({p}, {});
  std::map<std::string, Tensor> st;
  const int64_t t = (int64_t{1} << 25) + 3;
  st["m.0"] = Tensor::zeros({1});
  st["v.0"] = Tensor::zeros({1});
  st["t"] = Tensor::from_vector({2}, {static_cast<float>(t >> 20), static_cast<float>(t & 0xFFFFF)});
  a.load_state(st, "mem");
  EXPECT_EQ(a.steps(), t);
  std::map<std::string, Tensor> back;
  for (auto& [k, v] : a.state()) back[k] = v;
  nn::Adam b({p}, {});
  b.load_state(back, "mem");
  EXPECT_EQ(b.steps(), t);
}

TEST(Adam, LoadStateErrorsNameTheTensorAndOrigin) {
  Variable p(Tensor::zeros({2, 2}), true);
  nn::Adam a({p}, {});
  std::map<std::string, Tensor> st;
  for (auto& [k, v] : a.state()) st[k] = v;
  auto missing = st;
  missing.erase("v.0");
  try {
    a.load_state(missing, "opt.safetensors");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("'v.0'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("opt.safetensors"), std::string::npos) << e.what();
  }
  auto wrong = st;
  wrong["m.0"] = Tensor::zeros({4});
  try {
    a.load_state(wrong, "opt.safetensors");
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("'m.0'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("[4]"), std::string::npos) << e.what();
  }
}

TEST(ClipGradNorm, ReturnsTheNormAndScalesToMaxNorm) {
  Variable a(Tensor::zeros({2}), true), b(Tensor::zeros({1}), true), none(Tensor::zeros({3}), true);
  a.set_grad(Tensor::from_vector({2}, {3, 0}));
  b.set_grad(Tensor::from_vector({1}, {-4}));
  const float norm = nn::clip_grad_norm({a, b, none}, 1.0f);
  EXPECT_FLOAT_EQ(norm, 5.0f);
  EXPECT_NEAR(a.grad().data()[0], 0.6f, 1e-6f);
  EXPECT_NEAR(b.grad().data()[0], -0.8f, 1e-6f);
  EXPECT_FALSE(none.has_grad());
  // The joint norm is now max_norm.
  EXPECT_NEAR(nn::clip_grad_norm({a, b}, 10.0f), 1.0f, 1e-6f);
}

TEST(ClipGradNorm, LeavesSmallGradientsAlone) {
  Variable a(Tensor::zeros({2}), true);
  a.set_grad(Tensor::from_vector({2}, {0.3f, 0.4f}));
  EXPECT_NEAR(nn::clip_grad_norm({a}, 1.0f), 0.5f, 1e-7f);
  EXPECT_EQ(a.grad().to_vector(), (std::vector<float>{0.3f, 0.4f}));
  Variable z(Tensor::zeros({2}), true);
  z.set_grad(Tensor::zeros({2}));
  EXPECT_EQ(nn::clip_grad_norm({z}, 0.0f), 0.0f);  // no division by a zero norm
  EXPECT_EQ(z.grad().to_vector(), (std::vector<float>{0, 0}));
}

}  // namespace
