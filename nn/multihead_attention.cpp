#include "nn/multihead_attention.h"

#include <cmath>
#include <stdexcept>
#include <string>

#include "autograd/functions.h"
#include "nn/attention.h"
#include "tensor/ops.h"

namespace grevit::nn {

namespace ag = grevit::autograd;

Tensor causal_mask(int64_t n) {
  if (n < 0) throw std::invalid_argument("causal_mask: the size must be non-negative, got " + std::to_string(n));
  Tensor mask = Tensor::zeros({n, n});
  float* m = mask.data();
  for (int64_t i = 0; i < n; ++i)
    for (int64_t j = 0; j <= i; ++j) m[i * n + j] = 1.0f;
  return mask;
}

MultiheadAttention::MultiheadAttention(int64_t features, int64_t heads, Rng& rng) : features_(features), heads_(heads) {
  if (heads < 1 || features < 1 || features % heads != 0)
    throw std::invalid_argument("MultiheadAttention: " + std::to_string(features) + " features do not split into " +
                                std::to_string(heads) + " heads");
  query_ = register_module("query", std::make_shared<Linear>(features, features, rng));
  key_ = register_module("key", std::make_shared<Linear>(features, features, rng));
  value_ = register_module("value", std::make_shared<Linear>(features, features, rng));
  out_ = register_module("out", std::make_shared<Linear>(features, features, rng));
}

Variable MultiheadAttention::forward(const Variable& query, const Variable& key, const Variable& value,
                                     const Tensor& mask) const {
  for (const Variable* v : {&query, &key, &value})
    if (!v->defined()) throw std::invalid_argument("MultiheadAttention: an input is an undefined Variable");
  auto check = [&](const Variable& v, const char* what) {
    if (v.value().ndim() != 3 || v.dim(2) != features_)
      throw tensor::ShapeError(std::string("MultiheadAttention: ") + what + " " + tensor::shape_string(v.shape()) +
                               " must be [B, N, " + std::to_string(features_) + "]");
  };
  check(query, "query");
  check(key, "key");
  check(value, "value");
  const int64_t B = query.dim(0), Nq = query.dim(1), Nk = key.dim(1), H = heads_, dh = features_ / heads_;
  if (key.dim(0) != B || value.dim(0) != B || value.dim(1) != Nk)
    throw tensor::ShapeError("MultiheadAttention: query " + tensor::shape_string(query.shape()) + ", key " +
                             tensor::shape_string(key.shape()) + " and value " + tensor::shape_string(value.shape()) +
                             " must share the batch size, and key and value the length");
  // The scores are [B*H, Nq, Nk]: a shared [Nq, Nk] mask broadcasts over them as it is, a
  // per-batch one is repeated over the heads.
  Tensor scores_mask = mask;
  if (mask.defined()) {
    if (mask.shape() == Shape{B, Nq, Nk})
      scores_mask = tensor::add(Tensor::zeros({B, H, Nq, Nk}), mask.reshape({B, 1, Nq, Nk})).reshape({B * H, Nq, Nk});
    else if (mask.shape() != Shape{Nq, Nk})
      throw tensor::ShapeError("MultiheadAttention: mask " + tensor::shape_string(mask.shape()) + " must be [" +
                               std::to_string(Nq) + ", " + std::to_string(Nk) + "] or [" + std::to_string(B) + ", " +
                               std::to_string(Nq) + ", " + std::to_string(Nk) + "]");
  }
  // [B, N, features] -> [B, N, H, dh] -> [B, H, N, dh] -> [B*H, N, dh]
  auto heads = [&](const Variable& projected, int64_t n) {
    return ag::reshape(ag::transpose(ag::reshape(projected, {B, n, H, dh}), 1, 2), {B * H, n, dh});
  };
  Variable attended =
      dense_masked_attention_core(heads(query_->forward(query), Nq), heads(key_->forward(key), Nk),
                                  heads(value_->forward(value), Nk), scores_mask, 1.0f / std::sqrt(static_cast<float>(dh)));
  Variable merged = ag::reshape(ag::transpose(ag::reshape(attended, {B, H, Nq, dh}), 1, 2), {B, Nq, features_});
  return out_->forward(merged);
}

}  // namespace grevit::nn
