// Embedding (a learned table looked up by integer ids) and Dropout (train-time regularisation).
#pragma once

#include <vector>

#include "nn/module.h"

namespace grevit::nn {

// A [count, features] table; forward(ids, shape) returns the rows of `ids`, shaped
// [shape..., features]. The table starts standard normal, as PyTorch's. Gradients of a row used
// several times add up (autograd::index_select).
class Embedding : public Module {
 public:
  Embedding(int64_t count, int64_t features, Rng& rng);
  // ids: row-major, one per element of `shape` (each in [0, count), else std::invalid_argument
  // naming it). An empty shape with one id returns [features].
  Variable forward(const std::vector<int64_t>& ids, const Shape& shape) const;
  // A [ids.size(), features] lookup.
  Variable forward(const std::vector<int64_t>& ids) const;
  const Variable& weight() const { return weight_; }
  int64_t count() const { return weight_.dim(0); }
  int64_t features() const { return weight_.dim(1); }

 private:
  Variable weight_;
};

// Inverted dropout: in training mode each element is zeroed with probability p and the rest are
// scaled by 1 / (1 - p), so the expected value is unchanged and eval mode is the identity.
// The mask comes from the module's own generator, seeded at construction: the same seed and the
// same calls give the same masks (the generator is advanced by training-mode calls only).
class Dropout : public Module {
 public:
  explicit Dropout(float p, uint64_t seed = 0);
  Variable forward(const Variable& x) const;
  float p() const { return p_; }
  // The generator, for checkpoints that resume a run exactly.
  Rng& rng() const { return rng_; }

 private:
  float p_;
  mutable Rng rng_;  // forward is const as every module's; drawing a mask advances it
};

}  // namespace grevit::nn
