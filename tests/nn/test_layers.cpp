// Layers: forward values against hand-rolled loops, and gradient checks of parameters and inputs.
#include "nn/layers.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "nn/attention.h"
#include "tensor/ops.h"

namespace {

namespace ag = grevit::autograd;
namespace nn = grevit::nn;
namespace T = grevit::tensor;
using ag::Variable;
using T::Rng;
using T::Shape;
using T::Tensor;
using Vars = std::vector<Variable>;

Tensor randn(const Shape& s, uint64_t seed, float stddev = 1.0f) {
  Rng rng(seed);
  return T::randn(s, rng, stddev);
}

TEST(Linear, ForwardIsXWTransposePlusB) {
  Rng rng(1);
  nn::Linear lin(3, 2, rng);
  EXPECT_EQ(lin.weight().shape(), (Shape{2, 3}));
  EXPECT_EQ(lin.bias().shape(), (Shape{2}));
  const float bound = 1.0f / std::sqrt(3.0f);
  for (float w : lin.weight().value().to_vector()) {
    EXPECT_LE(std::fabs(w), bound);
  }
  for (float b : lin.bias().value().to_vector()) EXPECT_LE(std::fabs(b), bound);
  const Tensor x = Tensor::from_vector({2, 3}, {1, 2, 3, -1, 0, 4});
  Tensor y = lin.forward(Variable(x)).value();
  ASSERT_EQ(y.shape(), (Shape{2, 2}));
  const float* W = lin.weight().value().data();
  const float* b = lin.bias().value().data();
  for (int i = 0; i < 2; ++i)
    for (int o = 0; o < 2; ++o) {
      float ref = b[o];
      for (int k = 0; k < 3; ++k) ref += x.data()[i * 3 + k] * W[o * 3 + k];
      EXPECT_NEAR(y.data()[i * 2 + o], ref, 1e-5f);
    }
  nn::Linear nobias(3, 2, rng, false);
  Tensor y2 = nobias.forward(Variable(x)).value();
  for (int i = 0; i < 2; ++i)
    for (int o = 0; o < 2; ++o) {
      float ref = 0;
      for (int k = 0; k < 3; ++k) ref += x.data()[i * 3 + k] * nobias.weight().value().data()[o * 3 + k];
      EXPECT_NEAR(y2.data()[i * 2 + o], ref, 1e-5f);
    }
  EXPECT_THROW(nn::Linear(0, 2, rng), std::invalid_argument);
}

// Gradient check of the layer's op with respect to its input, weight and bias; then the module's
// own backward against hand-computed parameter gradients.
TEST(Linear, GradCheckInputAndParameters) {
  const Tensor x = randn({3, 4}, 2), w = randn({2, 4}, 3), b = randn({2}, 4);
  auto r = ag::gradcheck([](const Vars& v) { return ag::linear(v[0], v[1], v[2]); }, {x, w, b});
  EXPECT_TRUE(r.ok) << r.message;
  // Through the module itself: its parameters receive the gradient of a loss.
  Rng rng(5);
  nn::Linear lin(4, 2, rng);
  Variable xv(x, true);
  ag::sum_all(lin.forward(xv)).backward();
  ASSERT_TRUE(lin.weight().has_grad());
  // d sum(y) / dW[o,k] = sum_i x[i,k]; d / db = rows.
  for (int o = 0; o < 2; ++o)
    for (int k = 0; k < 4; ++k) {
      float ref = 0;
      for (int i = 0; i < 3; ++i) ref += x.data()[i * 4 + k];
      EXPECT_NEAR(lin.weight().grad().data()[o * 4 + k], ref, 1e-5f);
    }
  for (float g : lin.bias().grad().to_vector()) EXPECT_FLOAT_EQ(g, 3.0f);
}

TEST(LayerNormLayer, ForwardAndGradCheck) {
  nn::LayerNorm ln(5);
  ASSERT_EQ(ln.parameters().size(), 2u);
  EXPECT_EQ(ln.parameters()[0].value().to_vector(), std::vector<float>(5, 1.0f));
  EXPECT_EQ(ln.parameters()[1].value().to_vector(), std::vector<float>(5, 0.0f));
  const Tensor x = randn({2, 3, 5}, 9, 2.0f);
  Tensor y = ln.forward(Variable(x)).value();
  for (int r = 0; r < 6; ++r) {
    double m = 0, v = 0;
    for (int j = 0; j < 5; ++j) m += x.data()[r * 5 + j];
    m /= 5;
    for (int j = 0; j < 5; ++j) v += (x.data()[r * 5 + j] - m) * (x.data()[r * 5 + j] - m);
    v /= 5;
    for (int j = 0; j < 5; ++j)
      EXPECT_NEAR(y.data()[r * 5 + j], (x.data()[r * 5 + j] - m) / std::sqrt(v + 1e-5), 1e-4);
  }
  // Gradients w.r.t. the input, gamma and beta (non-trivial gamma/beta values).
  auto r = ag::gradcheck([](const Vars& v) { return ag::layer_norm(v[0], v[1], v[2], 1e-5f); },
                         {randn({3, 5}, 10, 1.5f), T::add_scalar(randn({5}, 11, 0.3f), 1.0f), randn({5}, 12)});
  EXPECT_TRUE(r.ok) << r.message;
  // The module's gradients reach its parameters: d sum(y) / d beta = number of rows.
  ag::sum_all(ln.forward(Variable(x, true))).backward();
  for (float g : ln.parameters()[1].grad().to_vector()) EXPECT_FLOAT_EQ(g, 6.0f);
  EXPECT_TRUE(ln.parameters()[0].has_grad());
}

TEST(MLPLayer, ForwardMatchesLayerByLayer) {
  Rng rng(13);
  nn::MLP mlp({3, 4, 2}, nn::Activation::ReLU, rng);
  const Tensor x = randn({5, 3}, 14);
  Tensor y = mlp.forward(Variable(x)).value();
  auto p = mlp.parameters();
  Tensor h = T::relu(T::linear(x, p[0].value(), p[1].value()));
  Tensor ref = T::linear(h, p[2].value(), p[3].value());  // no activation after the last layer
  EXPECT_TRUE(T::allclose(y, ref));
  // GELU and Tanh variants.
  nn::MLP g({3, 2, 2}, nn::Activation::GELU, rng), t({3, 2, 2}, nn::Activation::Tanh, rng);
  auto pg = g.parameters(), pt = t.parameters();
  EXPECT_TRUE(T::allclose(g.forward(Variable(x)).value(),
                          T::linear(T::gelu(T::linear(x, pg[0].value(), pg[1].value())), pg[2].value(), pg[3].value())));
  EXPECT_TRUE(T::allclose(t.forward(Variable(x)).value(),
                          T::linear(T::tanh(T::linear(x, pt[0].value(), pt[1].value())), pt[2].value(), pt[3].value())));
  EXPECT_THROW(nn::MLP({3}, nn::Activation::ReLU, rng), std::invalid_argument);
}

TEST(MLPLayer, GradCheckOfParametersAndInput) {
  for (nn::Activation act : {nn::Activation::Tanh, nn::Activation::GELU}) {
    auto r = ag::gradcheck(
        [act](const Vars& v) {
          return ag::linear(nn::activate(ag::linear(v[0], v[1], v[2]), act), v[3], v[4]);
        },
        {randn({2, 3}, 15), randn({4, 3}, 16), randn({4}, 17), randn({2, 4}, 18), randn({2}, 19)});
    EXPECT_TRUE(r.ok) << r.message;
  }
  // The module's backward reaches every parameter with the same values as that expression.
  Rng rng(20);
  nn::MLP mlp({3, 4, 2}, nn::Activation::Tanh, rng);
  const Tensor x = randn({2, 3}, 21);
  ag::sum_all(mlp.forward(Variable(x))).backward();
  auto p = mlp.parameters();
  Vars copies;
  for (auto& q : p) copies.emplace_back(q.value().clone(), true);
  ag::sum_all(ag::linear(ag::tanh(ag::linear(Variable(x), copies[0], copies[1])), copies[2], copies[3])).backward();
  for (size_t i = 0; i < p.size(); ++i) {
    ASSERT_TRUE(p[i].has_grad()) << i;
    EXPECT_TRUE(T::allclose(p[i].grad(), copies[i].grad())) << i;
  }
}

TEST(PositionalTableLayer, AddsTheTableAndRunsOnFewerPositions) {
  Rng rng(22);
  nn::PositionalTable pos(4, 3, rng, 0.5f);
  ASSERT_EQ(pos.table().shape(), (Shape{4, 3}));
  const Tensor x = randn({2, 4, 3}, 23);
  Tensor y = pos.forward(Variable(x)).value();
  const float* tb = pos.table().value().data();
  for (int b = 0; b < 2; ++b)
    for (int i = 0; i < 12; ++i) EXPECT_FLOAT_EQ(y.data()[b * 12 + i], x.data()[b * 12 + i] + tb[i]);
  // Fewer positions: the first rows of the table.
  const Tensor x2 = randn({2, 2, 3}, 24);
  Tensor y2 = pos.forward(Variable(x2)).value();
  ASSERT_EQ(y2.shape(), (Shape{2, 2, 3}));
  for (int b = 0; b < 2; ++b)
    for (int i = 0; i < 6; ++i) EXPECT_FLOAT_EQ(y2.data()[b * 6 + i], x2.data()[b * 6 + i] + tb[i]);
  // Gradient: rows used get the summed gradient over the batch, unused rows none.
  ag::sum_all(pos.forward(Variable(x2))).backward();
  const Tensor g = pos.table().grad();
  for (int i = 0; i < 6; ++i) EXPECT_FLOAT_EQ(g.data()[i], 2.0f);
  for (int i = 6; i < 12; ++i) EXPECT_FLOAT_EQ(g.data()[i], 0.0f);
  // Gradient check through the slice + broadcast add.
  auto r = ag::gradcheck([](const Vars& v) { return ag::add(v[0], ag::slice(v[1], 0, 0, 2)); },
                         {randn({2, 2, 3}, 25), randn({4, 3}, 26)});
  EXPECT_TRUE(r.ok) << r.message;
  // Too many positions or the wrong width are refused.
  EXPECT_THROW(pos.forward(Variable(Tensor::zeros({1, 5, 3}))), T::ShapeError);
  EXPECT_THROW(pos.forward(Variable(Tensor::zeros({1, 4, 2}))), T::ShapeError);
}

// ---- Dense masked self-attention against plain loops.

// Per-head softmax attention computed with loops from the module's own weights.
Tensor attention_reference(const nn::DenseMaskedSelfAttention& att, const Tensor& x, const Tensor& mask, int64_t H) {
  const int64_t B = x.dim(0), N = x.dim(1), F = x.dim(2), dh = F / H;
  const Tensor qkv = T::linear(x, att.qkv().weight().value(), att.qkv().bias().value());  // [B, N, 3F]
  Tensor merged = Tensor::zeros({B, N, F});
  const double scale = 1.0 / std::sqrt(static_cast<double>(dh));
  for (int64_t b = 0; b < B; ++b)
    for (int64_t h = 0; h < H; ++h)
      for (int64_t n = 0; n < N; ++n) {
        auto q = [&](int64_t d) { return qkv.data()[(b * N + n) * 3 * F + h * dh + d]; };
        std::vector<double> s(static_cast<size_t>(N));
        double mx = -1e300;
        for (int64_t m = 0; m < N; ++m) {
          double dot = 0;
          for (int64_t d = 0; d < dh; ++d) dot += q(d) * qkv.data()[(b * N + m) * 3 * F + F + h * dh + d];
          s[static_cast<size_t>(m)] = dot * scale;
          if (!mask.defined() || mask.data()[n * N + m] != 0) mx = std::max(mx, s[static_cast<size_t>(m)]);
        }
        double z = 0;
        for (int64_t m = 0; m < N; ++m) {
          const bool ok = !mask.defined() || mask.data()[n * N + m] != 0;
          s[static_cast<size_t>(m)] = ok ? std::exp(s[static_cast<size_t>(m)] - mx) : 0.0;
          z += s[static_cast<size_t>(m)];
        }
        for (int64_t d = 0; d < dh; ++d) {
          double acc = 0;
          for (int64_t m = 0; m < N; ++m)
            acc += s[static_cast<size_t>(m)] / z * qkv.data()[(b * N + m) * 3 * F + 2 * F + h * dh + d];
          merged.data()[(b * N + n) * F + h * dh + d] = static_cast<float>(acc);
        }
      }
  return T::linear(merged, att.out().weight().value(), att.out().bias().value());
}

TEST(Attention, AllOnesMaskEqualsHandRolledAttention) {
  Rng rng(30);
  const int64_t F = 8, H = 2;
  nn::DenseMaskedSelfAttention att(F, H, rng);
  EXPECT_EQ((std::vector<std::string>{att.named_parameters()[0].first, att.named_parameters()[2].first}),
            (std::vector<std::string>{"qkv.weight", "out.weight"}));
  const Tensor x = randn({2, 5, F}, 31);
  const Tensor ones = Tensor::ones({5, 5});
  Tensor y = att.forward(Variable(x), ones).value();
  ASSERT_EQ(y.shape(), (Shape{2, 5, F}));
  const Tensor ref = attention_reference(att, x, Tensor(), H);
  EXPECT_LE(T::max_abs_diff(y, ref), 1e-5f);
  // No mask at all is the same as an all-ones mask.
  EXPECT_LE(T::max_abs_diff(att.forward(Variable(x)).value(), y), 1e-6f);
}

TEST(Attention, MaskedKeysGetZeroWeight) {
  Rng rng(32);
  const int64_t F = 6, H = 3, N = 4;
  nn::DenseMaskedSelfAttention att(F, H, rng);
  // A causal mask: query n sees keys 0..n.
  Tensor mask = Tensor::zeros({N, N});
  for (int n = 0; n < N; ++n)
    for (int m = 0; m <= n; ++m) mask.data()[n * N + m] = 1.0f;
  const Tensor x = randn({1, N, F}, 33);
  Tensor y = att.forward(Variable(x), mask).value();
  EXPECT_LE(T::max_abs_diff(y, attention_reference(att, x, mask, H)), 1e-5f);
  // Changing the last token (a key masked for every earlier query) leaves earlier outputs unchanged.
  Tensor x2 = x.clone();
  for (int d = 0; d < F; ++d) x2.data()[(N - 1) * F + d] += 5.0f;
  Tensor y2 = att.forward(Variable(x2), mask).value();
  for (int i = 0; i < (N - 1) * F; ++i) EXPECT_FLOAT_EQ(y2.data()[i], y.data()[i]) << i;
  bool last_changed = false;
  for (int d = 0; d < F; ++d) last_changed = last_changed || y2.data()[(N - 1) * F + d] != y.data()[(N - 1) * F + d];
  EXPECT_TRUE(last_changed);
}

TEST(Attention, CoreGradCheck) {
  // The attention core with a mask, through q, k and v.
  const Tensor mask = Tensor::from_vector({3, 3}, {1, 0, 1, 1, 1, 0, 0, 1, 1});
  auto r = ag::gradcheck(
      [&](const Vars& v) { return nn::dense_masked_attention_core(v[0], v[1], v[2], mask, 0.7f); },
      {randn({2, 3, 2}, 34), randn({2, 3, 2}, 35), randn({2, 3, 2}, 36)});
  EXPECT_TRUE(r.ok) << r.message;
}

TEST(Attention, ModuleGradCheckOfInputAndParameters) {
  Rng rng(37);
  const int64_t F = 4, H = 2, N = 3;
  nn::DenseMaskedSelfAttention att(F, H, rng);
  const Tensor mask = Tensor::from_vector({N, N}, {1, 1, 0, 0, 1, 1, 1, 0, 1});
  auto params = att.parameters();  // qkv.weight, qkv.bias, out.weight, out.bias
  ASSERT_EQ(params.size(), 4u);
  std::vector<Tensor> inputs{randn({2, N, F}, 38)};
  for (auto& p : params) inputs.push_back(p.value().clone());
  // The module's forward with its parameters replaced by the check's variables: copy the module's
  // computation op for op, then confirm it matches the module's own output.
  auto forward = [&](const Vars& v) {
    const int64_t B = v[0].dim(0), dh = F / H;
    Variable qkv = ag::transpose(ag::reshape(ag::linear(v[0], v[1], v[2]), {B, N, 3 * H, dh}), 1, 2);
    auto part = [&](int64_t i) { return ag::reshape(ag::slice(qkv, 1, i * H, (i + 1) * H), {B * H, N, dh}); };
    Variable a = nn::dense_masked_attention_core(part(0), part(1), part(2), mask, 1.0f / std::sqrt(float(dh)));
    Variable merged = ag::reshape(ag::transpose(ag::reshape(a, {B, H, N, dh}), 1, 2), {B, N, F});
    return ag::linear(merged, v[3], v[4]);
  };
  {
    Vars same{Variable(inputs[0])};
    for (auto& p : params) same.push_back(Variable(p.value()));
    EXPECT_LE(T::max_abs_diff(forward(same).value(), att.forward(Variable(inputs[0]), mask).value()), 1e-6f);
  }
  auto r = ag::gradcheck(forward, inputs);
  EXPECT_TRUE(r.ok) << r.message;
  // The module's own backward gives its parameters the same gradients as the check's graph.
  Variable xv(inputs[0].clone(), true);
  ag::sum_all(att.forward(xv, mask)).backward();
  Vars copies{Variable(inputs[0].clone(), true)};
  for (auto& p : params) copies.emplace_back(p.value().clone(), true);
  ag::sum_all(forward(copies)).backward();
  EXPECT_TRUE(T::allclose(xv.grad(), copies[0].grad(), 1e-4f, 1e-5f));
  for (size_t i = 0; i < params.size(); ++i)
    EXPECT_TRUE(T::allclose(params[i].grad(), copies[i + 1].grad(), 1e-4f, 1e-5f)) << att.named_parameters()[i].first;
}

TEST(Attention, ShapeErrors) {
  Rng rng(39);
  EXPECT_THROW(nn::DenseMaskedSelfAttention(6, 4, rng), std::invalid_argument);
  nn::DenseMaskedSelfAttention att(4, 2, rng);
  EXPECT_THROW(att.forward(Variable(Tensor::zeros({2, 3, 5}))), T::ShapeError);
  EXPECT_THROW(att.forward(Variable(Tensor::zeros({3, 4}))), T::ShapeError);
}

}  // namespace
