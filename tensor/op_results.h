// The results of the tensor ops that return more than one tensor (tensor/ops.h).
#pragma once

#include <cstdint>
#include <vector>

#include "tensor/tensor.h"

namespace grevit::tensor {

// max along a dimension.
struct MaxResult {
  Tensor values;
  std::vector<int64_t> indices;  // first index of the maximum, one per reduced row
};

// Gradients of linear (dx is undefined when not asked for, dbias when there is no bias).
struct LinearGrads {
  Tensor dx, dweight, dbias;
};

// LayerNorm's output and the statistics its backward reuses.
struct LayerNormResult {
  Tensor y, mean, rstd;  // mean and rstd have the input's shape without the last dimension
};

struct LayerNormGrads {
  Tensor dx, dgamma, dbeta;
};

}  // namespace grevit::tensor
