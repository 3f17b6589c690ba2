// Central-difference gradient checking: the test oracle for every differentiable op and layer.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "autograd/variable.h"

namespace grevit::autograd {

struct GradCheckOptions {
  float eps = 1e-2f;   // float32: large steps keep the rounding error of the difference small
  float atol = 2e-3f;
  float rtol = 2e-2f;
  uint64_t seed = 7;   // for the random projection that makes a non-scalar output scalar
};

struct GradCheckResult {
  bool ok = true;
  float max_abs_error = 0.0f;
  std::string message;  // the first mismatch: input, element, analytic and numeric values
};

// Compares backward() of L = sum(f(inputs) * R), R a fixed random tensor, with
// (L(x + eps e_i) - L(x - eps e_i)) / (2 eps) for every element of every input.
GradCheckResult gradcheck(const std::function<Variable(const std::vector<Variable>&)>& f,
                          const std::vector<Tensor>& inputs, const GradCheckOptions& options = {});

// The same check for variables held inside f (a layer's parameters): compares their gradients
// from one backward of L = sum(f() * R) with central differences, for the first
// `elements_per_variable` elements of each (all when 0). Values are restored afterwards.
GradCheckResult gradcheck_parameters(const std::function<Variable()>& f, const std::vector<Variable>& variables,
                                     const GradCheckOptions& options = {}, int64_t elements_per_variable = 0);

}  // namespace grevit::autograd
