#include "nn/embedding.h"

#include <stdexcept>
#include <string>

#include "autograd/functions.h"
#include "autograd/selection.h"

namespace grevit::nn {

namespace ag = grevit::autograd;

Embedding::Embedding(int64_t count, int64_t features, Rng& rng) {
  if (count < 1 || features < 1)
    throw std::invalid_argument("Embedding: count and features must be positive, got " + std::to_string(count) +
                                " x " + std::to_string(features));
  weight_ = register_parameter("weight", tensor::randn({count, features}, rng));
}

Variable Embedding::forward(const std::vector<int64_t>& ids, const Shape& shape) const {
  if (tensor::shape_numel(shape) != static_cast<int64_t>(ids.size()))
    throw std::invalid_argument("Embedding: " + std::to_string(ids.size()) + " ids for shape " +
                                tensor::shape_string(shape) + ", which holds " +
                                std::to_string(tensor::shape_numel(shape)));
  for (size_t i = 0; i < ids.size(); ++i)
    if (ids[i] < 0 || ids[i] >= count())
      throw std::invalid_argument("Embedding: id " + std::to_string(ids[i]) + " at position " + std::to_string(i) +
                                  " is outside the table's [0, " + std::to_string(count()) + ")");
  Shape out = shape;
  out.push_back(features());
  return ag::reshape(ag::index_select(weight_, 0, ids), out);
}

Variable Embedding::forward(const std::vector<int64_t>& ids) const {
  return forward(ids, {static_cast<int64_t>(ids.size())});
}

Dropout::Dropout(float p, uint64_t seed) : p_(p), rng_(seed) {
  if (!(p >= 0.0f && p <= 1.0f))
    throw std::invalid_argument("Dropout: p must be in [0, 1], got " + std::to_string(p));
}

Variable Dropout::forward(const Variable& x) const {
  if (!x.defined()) throw std::invalid_argument("Dropout: the input is an undefined Variable");
  if (!is_training() || p_ == 0.0f) return x;
  // The mask holds 0 or 1 / (1 - p); with p = 1 every element is dropped (no division by zero).
  Tensor mask = Tensor::empty(x.shape());
  float* m = mask.data();
  const float keep_scale = p_ < 1.0f ? 1.0f / (1.0f - p_) : 0.0f;
  for (int64_t i = 0; i < mask.numel(); ++i) m[i] = rng_.uniform() < p_ ? 0.0f : keep_scale;
  return ag::mul(x, Variable(mask));
}

}  // namespace grevit::nn
