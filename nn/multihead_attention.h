// Multi-head attention with separate query, key and value inputs (cross-attention, or a causal
// language model's self-attention with the same tensor passed three times), and the causal mask.
#pragma once

#include "nn/layers.h"

namespace grevit::nn {

// [n, n] with 1 where query i may attend key j (j <= i) and 0 above the diagonal: the mask of a
// causal (autoregressive) model, in the convention of tensor::softmax and the attention modules.
Tensor causal_mask(int64_t n);

class MultiheadAttention : public Module {
 public:
  // features split into `heads` heads of features / heads each; separate projections for query,
  // key and value ("query", "key", "value") and the output ("out").
  MultiheadAttention(int64_t features, int64_t heads, Rng& rng);
  // query [B, Nq, features]; key and value [B, Nk, features]. mask (may be undefined): 1 where
  // a query may attend a key, 0 elsewhere; [Nq, Nk] for every batch entry or [B, Nq, Nk], one
  // per batch entry (padding differs between sequences). A query with every key masked gets a
  // zero attention output (the output projection's bias alone), never NaN. Returns [B, Nq, features].
  Variable forward(const Variable& query, const Variable& key, const Variable& value,
                   const Tensor& mask = Tensor()) const;
  const Linear& query_projection() const { return *query_; }
  const Linear& key_projection() const { return *key_; }
  const Linear& value_projection() const { return *value_; }
  const Linear& out_projection() const { return *out_; }

 private:
  int64_t features_, heads_;
  std::shared_ptr<Linear> query_, key_, value_, out_;
};

}  // namespace grevit::nn
