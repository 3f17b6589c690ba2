// Basic layers. Each forward takes and returns Variables and works on the last dimension, so a
// [batch, tokens, features] input needs no reshaping.
#pragma once

#include <vector>

#include "nn/module.h"

namespace grevit::nn {

// y = x W^T + b. W is [out, in] and both W and b start uniform in +-1/sqrt(in), as PyTorch does.
class Linear : public Module {
 public:
  Linear(int64_t in_features, int64_t out_features, Rng& rng, bool bias = true);
  Variable forward(const Variable& x) const;
  // residual + forward(x), fused (autograd::linear_residual).
  Variable forward_residual(const Variable& x, const Variable& residual) const;
  const Variable& weight() const { return weight_; }
  const Variable& bias() const { return bias_; }

 private:
  Variable weight_, bias_;
};

// y = (x - mean) / sqrt(var + eps) * gamma + beta over the last dimension.
class LayerNorm : public Module {
 public:
  explicit LayerNorm(int64_t features, float eps = 1e-5f);
  Variable forward(const Variable& x) const;

 private:
  Variable gamma_, beta_;
  float eps_;
};

enum class Activation { ReLU, GELU, Tanh };
Variable activate(const Variable& x, Activation a);

// Linear layers of the given sizes with the activation between them (none after the last).
class MLP : public Module {
 public:
  MLP(const std::vector<int64_t>& sizes, Activation activation, Rng& rng);
  Variable forward(const Variable& x) const;
  // residual + forward(x), the residual added by the last layer (Linear::forward_residual).
  Variable forward_residual(const Variable& x, const Variable& residual) const;

 private:
  std::vector<std::shared_ptr<Linear>> layers_;
  Activation activation_;
};

// A learned [positions, features] table added to a [..., positions, features] input. forward
// may use only the first `positions` rows (a smaller grid), which is how a model trained on one
// token count runs on fewer.
class PositionalTable : public Module {
 public:
  PositionalTable(int64_t positions, int64_t features, Rng& rng, float stddev = 0.02f);
  Variable forward(const Variable& x) const;
  const Variable& table() const { return table_; }

 private:
  Variable table_;
};

}  // namespace grevit::nn
