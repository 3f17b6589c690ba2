#include "nn/layers.h"

#include <cmath>
#include <stdexcept>

#include "autograd/functions.h"

namespace grevit::nn {

namespace ag = grevit::autograd;

Linear::Linear(int64_t in_features, int64_t out_features, Rng& rng, bool bias) {
  if (in_features < 1 || out_features < 1)
    throw std::invalid_argument("Linear: sizes must be positive, got " + std::to_string(in_features) + " -> " +
                                std::to_string(out_features));
  const float bound = 1.0f / std::sqrt(static_cast<float>(in_features));
  weight_ = register_parameter("weight", tensor::uniform({out_features, in_features}, rng, -bound, bound));
  if (bias) bias_ = register_parameter("bias", tensor::uniform({out_features}, rng, -bound, bound));
}

Variable Linear::forward(const Variable& x) const { return ag::linear(x, weight_, bias_); }

Variable Linear::forward_residual(const Variable& x, const Variable& residual) const {
  return ag::linear_residual(x, weight_, bias_, residual);
}

LayerNorm::LayerNorm(int64_t features, float eps) : eps_(eps) {
  gamma_ = register_parameter("weight", Tensor::ones({features}));
  beta_ = register_parameter("bias", Tensor::zeros({features}));
}

Variable LayerNorm::forward(const Variable& x) const { return ag::layer_norm(x, gamma_, beta_, eps_); }

Variable activate(const Variable& x, Activation a) {
  switch (a) {
    case Activation::ReLU:
      return ag::relu(x);
    case Activation::GELU:
      return ag::gelu(x);
    case Activation::Tanh:
      return ag::tanh(x);
  }
  return x;
}

MLP::MLP(const std::vector<int64_t>& sizes, Activation activation, Rng& rng) : activation_(activation) {
  if (sizes.size() < 2) throw std::invalid_argument("MLP: needs at least an input and an output size");
  for (size_t i = 0; i + 1 < sizes.size(); ++i)
    layers_.push_back(register_module(std::to_string(i), std::make_shared<Linear>(sizes[i], sizes[i + 1], rng)));
}

Variable MLP::forward(const Variable& x) const {
  Variable h = x;
  for (size_t i = 0; i < layers_.size(); ++i) {
    h = layers_[i]->forward(h);
    if (i + 1 < layers_.size()) h = activate(h, activation_);
  }
  return h;
}

Variable MLP::forward_residual(const Variable& x, const Variable& residual) const {
  Variable h = x;
  for (size_t i = 0; i + 1 < layers_.size(); ++i) h = activate(layers_[i]->forward(h), activation_);
  return layers_.empty() ? ag::add(x, residual) : layers_.back()->forward_residual(h, residual);
}

PositionalTable::PositionalTable(int64_t positions, int64_t features, Rng& rng, float stddev) {
  table_ = register_parameter("table", tensor::randn({positions, features}, rng, stddev));
}

Variable PositionalTable::forward(const Variable& x) const {
  const int64_t n = x.dim(-2);
  if (n > table_.dim(0) || x.dim(-1) != table_.dim(1))
    throw tensor::ShapeError("PositionalTable: input " + tensor::shape_string(x.shape()) + " needs at most " +
                             std::to_string(table_.dim(0)) + " positions of " + std::to_string(table_.dim(1)) +
                             " features");
  Variable rows = n == table_.dim(0) ? table_ : ag::slice(table_, 0, 0, n);
  return ag::add(x, rows);
}

}  // namespace grevit::nn
