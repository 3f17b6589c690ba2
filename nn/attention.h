// Dense masked multi-head self-attention: the plain reference that the fused grid-neighbourhood
// kernel (neighbourhood_attention_kernel.h) is tested and benchmarked against.
#pragma once

#include "nn/layers.h"

namespace grevit::nn {

class DenseMaskedSelfAttention : public Module {
 public:
  DenseMaskedSelfAttention(int64_t features, int64_t heads, Rng& rng);
  // x: [B, N, features]; mask: [N, N] with 1 where query n may attend key m, 0 elsewhere
  // (undefined = attend everywhere). Returns [B, N, features].
  Variable forward(const Variable& x, const Tensor& mask = Tensor()) const;
  const Linear& qkv() const { return *qkv_; }
  const Linear& out() const { return *out_; }

 private:
  int64_t features_, heads_;
  std::shared_ptr<Linear> qkv_, out_;
};

// softmax(Q K^T * scale, mask) V on per-head tensors [B*H, N, dh]: the attention core alone.
Variable dense_masked_attention_core(const Variable& q, const Variable& k, const Variable& v, const Tensor& mask,
                                     float scale);

}  // namespace grevit::nn
