#include "autograd/gradcheck.h"

#include <cmath>
#include <sstream>

#include "tensor/random.h"

namespace grevit::autograd {

namespace {

double projected(const Tensor& out, const Tensor& r) {
  double s = 0.0;
  for (int64_t i = 0; i < out.numel(); ++i) s += static_cast<double>(out.data()[i]) * r.data()[i];
  return s;
}

}  // namespace

GradCheckResult gradcheck(const std::function<Variable(const std::vector<Variable>&)>& f,
                          const std::vector<Tensor>& inputs, const GradCheckOptions& options) {
  GradCheckResult result;
  std::vector<Variable> vars;
  for (const Tensor& t : inputs) vars.emplace_back(t.clone(), true);
  Variable out = f(vars);
  tensor::Rng rng(options.seed);
  const Tensor r = tensor::randn(out.shape(), rng);
  out.backward(r);

  for (size_t k = 0; k < vars.size(); ++k) {
    Tensor x = vars[k].value().clone();
    for (int64_t i = 0; i < x.numel(); ++i) {
      auto eval = [&](float delta) {
        std::vector<Variable> shifted;
        for (size_t j = 0; j < vars.size(); ++j) {
          Tensor v = vars[j].value().clone();
          if (j == k) v.data()[i] = x.data()[i] + delta;
          shifted.emplace_back(v, false);
        }
        NoGradGuard guard;
        return projected(f(shifted).value(), r);
      };
      const double numeric = (eval(options.eps) - eval(-options.eps)) / (2.0 * options.eps);
      const double analytic = vars[k].has_grad() ? vars[k].grad().data()[i] : 0.0;
      const double err = std::fabs(numeric - analytic);
      result.max_abs_error = std::max(result.max_abs_error, static_cast<float>(err));
      if (result.ok && err > options.atol + options.rtol * std::fabs(numeric)) {
        result.ok = false;
        std::ostringstream os;
        os << "input " << k << " element " << i << ": analytic " << analytic << ", numeric " << numeric;
        result.message = os.str();
      }
    }
  }
  return result;
}

GradCheckResult gradcheck_parameters(const std::function<Variable()>& f, const std::vector<Variable>& variables,
                                     const GradCheckOptions& options, int64_t elements_per_variable) {
  GradCheckResult result;
  for (Variable v : variables) v.zero_grad();
  Variable out = f();
  tensor::Rng rng(options.seed);
  const Tensor r = tensor::randn(out.shape(), rng);
  out.backward(r);
  auto loss = [&] {
    NoGradGuard guard;
    return projected(f().value(), r);
  };
  for (size_t k = 0; k < variables.size(); ++k) {
    Variable v = variables[k];
    float* w = v.value().data();
    const int64_t n = elements_per_variable > 0 ? std::min(elements_per_variable, v.value().numel()) : v.value().numel();
    for (int64_t i = 0; i < n; ++i) {
      const float keep = w[i];
      w[i] = keep + options.eps;
      const double up = loss();
      w[i] = keep - options.eps;
      const double down = loss();
      w[i] = keep;
      const double numeric = (up - down) / (2.0 * options.eps);
      const double analytic = v.has_grad() ? v.grad().data()[i] : 0.0;
      const double err = std::fabs(numeric - analytic);
      result.max_abs_error = std::max(result.max_abs_error, static_cast<float>(err));
      if (result.ok && err > options.atol + options.rtol * std::fabs(numeric)) {
        result.ok = false;
        std::ostringstream os;
        os << "variable " << k << " element " << i << ": analytic " << analytic << ", numeric " << numeric;
        result.message = os.str();
      }
    }
  }
  return result;
}

}  // namespace grevit::autograd
