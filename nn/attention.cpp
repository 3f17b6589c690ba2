#include "nn/attention.h"

#include <cmath>
#include <stdexcept>

#include "autograd/functions.h"

namespace grevit::nn {

namespace ag = grevit::autograd;

DenseMaskedSelfAttention::DenseMaskedSelfAttention(int64_t features, int64_t heads, Rng& rng)
    : features_(features), heads_(heads) {
  if (heads < 1 || features % heads != 0)
    throw std::invalid_argument("DenseMaskedSelfAttention: " + std::to_string(features) +
                                " features do not split into " + std::to_string(heads) + " heads");
  qkv_ = register_module("qkv", std::make_shared<Linear>(features, 3 * features, rng));
  out_ = register_module("out", std::make_shared<Linear>(features, features, rng));
}

Variable dense_masked_attention_core(const Variable& q, const Variable& k, const Variable& v, const Tensor& mask,
                                     float scale) {
  Variable scores = ag::mul_scalar(ag::matmul(q, k, false, true), scale);
  return ag::matmul(ag::softmax(scores, mask), v);
}

Variable DenseMaskedSelfAttention::forward(const Variable& x, const Tensor& mask) const {
  if (x.value().ndim() != 3 || x.dim(2) != features_)
    throw tensor::ShapeError("DenseMaskedSelfAttention: input " + tensor::shape_string(x.shape()) + " must be [B, N, " +
                             std::to_string(features_) + "]");
  const int64_t B = x.dim(0), N = x.dim(1), H = heads_, dh = features_ / heads_;
  // [B, N, 3H, dh] -> [B, 3H, N, dh] -> q, k, v each [B*H, N, dh]
  Variable qkv = ag::transpose(ag::reshape(qkv_->forward(x), {B, N, 3 * H, dh}), 1, 2);
  auto part = [&](int64_t i) { return ag::reshape(ag::slice(qkv, 1, i * H, (i + 1) * H), {B * H, N, dh}); };
  Variable attended = dense_masked_attention_core(part(0), part(1), part(2), mask,
                                                  1.0f / std::sqrt(static_cast<float>(dh)));
  // [B*H, N, dh] -> [B, H, N, dh] -> [B, N, H, dh] -> [B, N, features]
  Variable merged = ag::reshape(ag::transpose(ag::reshape(attended, {B, H, N, dh}), 1, 2), {B, N, features_});
  return out_->forward(merged);
}

}  // namespace grevit::nn
