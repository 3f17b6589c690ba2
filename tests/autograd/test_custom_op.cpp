// The custom op of docs/library.md, built and checked as the page shows it: softplus with its
// backward, a gradient check, and a hand-computed value.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "tensor/ops.h"
#include "tensor/random.h"

namespace {

namespace ag = grevit::autograd;
namespace T = grevit::tensor;
using ag::Variable;
using T::Tensor;

// softplus(x) = log(1 + e^x); its derivative is sigmoid(x).
Variable softplus(const Variable& x) {
  const Tensor v = x.value();
  Tensor out = T::log(T::add_scalar(T::exp(v), 1.0f));
  return ag::make_result(
      out, {x},
      [v](const Tensor& grad_out) { return std::vector<Tensor>{T::mul(grad_out, T::sigmoid(v))}; },
      "softplus", {v});  // v is read by the backward: its version is checked
}

TEST(CustomOp, SoftplusAsInTheDocs) {
  T::Rng rng(1);
  const ag::GradCheckResult r =
      ag::gradcheck([](const std::vector<Variable>& in) { return softplus(in[0]); }, {T::randn({3, 4}, rng)});
  EXPECT_TRUE(r.ok) << r.message;
  Variable x(Tensor::from_vector({2}, {0, 1}), true);
  ag::sum_all(softplus(x)).backward();
  EXPECT_NEAR(x.grad().data()[0], 0.5f, 1e-6f);
  EXPECT_NEAR(x.grad().data()[1], 1.0f / (1.0f + std::exp(-1.0f)), 1e-6f);
  // Changing the saved input before the backward is refused, naming the op.
  Variable y(Tensor::from_vector({1}, {0}), true);
  Variable loss = ag::sum_all(softplus(y));
  y.update_in_place()[0] = 1.0f;
  try {
    loss.backward();
    ADD_FAILURE() << "expected an error";
  } catch (const std::logic_error& e) {
    EXPECT_NE(std::string(e.what()).find("softplus"), std::string::npos) << e.what();
  }
}

}  // namespace
