// Differentiable ops whose gradient flows to a selected element: elementwise maximum / minimum,
// clamp, abs, where, max / min over an axis (the gradient goes to the arg-max), index_select.
//
// At a tie or a kink the gradient is a fixed subgradient, as in PyTorch: maximum / minimum of
// two equal values give each half; abs gives 0 at 0; clamp passes the gradient on [lo, hi]
// (its ends included) and 0 outside; max / min over an axis give it all to the first index of
// the extremum.
#pragma once

#include <vector>

#include "autograd/variable.h"

namespace grevit::autograd {

Variable maximum(const Variable& a, const Variable& b);  // broadcasting, as add
Variable minimum(const Variable& a, const Variable& b);
Variable clamp(const Variable& a, float lo, float hi);
Variable abs(const Variable& a);
// a where cond (a constant) is non-zero, b elsewhere; the shapes broadcast together. Each input
// gets the output gradient where it was chosen and 0 elsewhere.
Variable where(const Tensor& cond, const Variable& a, const Variable& b);

// Values and first indices of the extremum along `dim` (as torch.max(x, dim)); indices has one
// entry per output element, row-major.
struct ExtremumResult {
  Variable values;
  std::vector<int64_t> indices;
};
ExtremumResult max(const Variable& a, int dim, bool keepdim = false);
ExtremumResult min(const Variable& a, int dim, bool keepdim = false);

// The entries `indices` along `dim` (repeats allowed: their gradients add up).
Variable index_select(const Variable& a, int dim, const std::vector<int64_t>& indices);

}  // namespace grevit::autograd
