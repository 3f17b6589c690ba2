// In-place writes to tensors saved for a backward are refused by name (the storage version
// check), writes to tensors no backward reads are not; undefined Variables are refused by the
// accessor or op that met them.
#include <gtest/gtest.h>

#include <functional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "autograd/functions.h"
#include "tensor/ops.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::error_message;
using grevit::test::contains;

namespace ag = grevit::autograd;
namespace T = grevit::tensor;
using ag::Variable;
using T::Tensor;

TEST(InPlace, WriteToASavedInputIsRefusedNamingTheOp) {
  // The case: without the check w.grad came out 10 (2 * the new value), not 2.
  Variable w(Tensor::from_vector({2}, {1.0f, 2.0f}), true);
  Variable loss = ag::sum_all(ag::mul(w, w));
  w.value().data()[0] = 5.0f;
  const std::string m = error_message<std::logic_error>([&] { loss.backward(); });
  EXPECT_TRUE(contains(m, "mul")) << m;
  EXPECT_TRUE(contains(m, "modified by an in-place")) << m;
  EXPECT_FALSE(w.has_grad());
}

TEST(InPlace, WriteToASavedOutputIsRefused) {
  Variable x(Tensor::from_vector({3}, {0.0f, 1.0f, 2.0f}), true);
  Variable y = ag::exp(x);
  y.value().data()[1] = 0.0f;
  const std::string m = error_message<std::logic_error>([&] { ag::sum_all(y).backward(); });
  EXPECT_TRUE(contains(m, "exp")) << m;
}

TEST(InPlace, WriteThroughAViewIsSeen) {
  Variable w(Tensor::from_vector({2, 2}, {1, 2, 3, 4}), true);
  Variable x(Tensor::from_vector({1, 2}, {1, -1}), true);  // so x's gradient reads w
  Variable loss = ag::sum_all(ag::linear(x, w, Variable()));
  Tensor view = w.value().rows(1, 2).reshape({2});
  view.data()[0] = 7.0f;
  EXPECT_TRUE(contains(error_message<std::logic_error>([&] { loss.backward(); }), "linear"));
}

TEST(InPlace, WriteToAValueNoBackwardReadsIsAllowed) {
  // add saves no value (its gradient is the output's), so changing its input changes nothing.
  Variable a(Tensor::from_vector({2}, {1, 2}), true), b(Tensor::from_vector({2}, {3, 4}), true);
  Variable loss = ag::sum_all(ag::add(a, b));
  a.value().data()[0] = 9.0f;
  loss.backward();
  EXPECT_EQ(a.grad().to_vector(), (std::vector<float>{1, 1}));
}

TEST(InPlace, WriteAfterTheBackwardIsAllowed) {
  Variable w(Tensor::from_vector({2}, {1.0f, 2.0f}), true);
  ag::sum_all(ag::mul(w, w)).backward();
  w.value().data()[0] = 5.0f;
  w.zero_grad();
  ag::sum_all(ag::mul(w, w)).backward();
  EXPECT_EQ(w.grad().to_vector(), (std::vector<float>{10, 4}));
}

TEST(InPlace, NoGradResultsRecordNothingToCheck) {
  Variable w(Tensor::from_vector({2}, {1.0f, 2.0f}), true);
  Variable y;
  {
    ag::NoGradGuard guard;
    y = ag::mul(w, w);
  }
  w.value().data()[0] = 5.0f;
  EXPECT_EQ(y.value().to_vector(), (std::vector<float>{1, 4}));
}



TEST(InPlace, UpdateInPlaceBumpsTheVersionAndRefusesOpResults) {
  Variable w(Tensor::from_vector({2}, {1.0f, 2.0f}), true);
  Variable loss = ag::sum_all(ag::mul(w, w));
  const uint64_t v0 = w.value().version();
  w.update_in_place()[0] = 3.0f;
  EXPECT_EQ(w.value().version(), v0 + 1);
  EXPECT_TRUE(contains(error_message<std::logic_error>([&] { loss.backward(); }), "mul"));
  Variable y = ag::exp(w);
  EXPECT_TRUE(contains(error_message<std::logic_error>([&] { y.update_in_place(); }), "exp"));
  EXPECT_TRUE(contains(error_message<std::invalid_argument>([] { Variable().update_in_place(); }), "undefined"));
}

TEST(InPlace, CustomOpsDeclareWhatTheySaved) {
  Variable w(Tensor::from_vector({2}, {1.0f, 2.0f}), true);
  const Tensor saved = w.value();
  auto twice_w_squared = [&] {
    return ag::make_result(
        T::mul(saved, saved), {w},
        [saved](const Tensor& g) { return std::vector<Tensor>{T::mul_scalar(T::mul(g, saved), 2.0f)}; },
        "twice_w_squared", {saved});
  };
  ag::sum_all(twice_w_squared()).backward();
  EXPECT_EQ(w.grad().to_vector(), (std::vector<float>{2, 4}));
  Variable loss = ag::sum_all(twice_w_squared());
  w.update_in_place()[1] = 0.0f;
  EXPECT_TRUE(contains(error_message<std::logic_error>([&] { loss.backward(); }), "twice_w_squared"));
}

TEST(Undefined, GradientBeforeAnyBackwardThrowsInsteadOfCrashing) {
  Variable p(Tensor::from_vector({2}, {1.0f, 2.0f}), true);
  EXPECT_FALSE(p.has_grad());
  const std::string m = error_message<std::invalid_argument>([&] { (void)p.grad().data(); });
  EXPECT_TRUE(contains(m, "undefined")) << m;
}

TEST(Undefined, VariableAccessorsThrowNamingTheAccessor) {
  Variable u;
  EXPECT_FALSE(u.defined());
  EXPECT_FALSE(u.requires_grad());
  for (auto [name, call] : std::vector<std::pair<std::string, std::function<void()>>>{
           {"value()", [&] { (void)u.value(); }},
           {"shape()", [&] { (void)u.shape(); }},
           {"dim()", [&] { (void)u.dim(0); }},
           {"is_leaf()", [&] { (void)u.is_leaf(); }},
           {"grad()", [&] { (void)u.grad(); }},
           {"has_grad()", [&] { (void)u.has_grad(); }},
           {"set_grad()", [&] { u.set_grad(Tensor::ones({1})); }},
           {"mutable_grad()", [&] { (void)u.mutable_grad(); }},
           {"zero_grad()", [&] { u.zero_grad(); }},
           {"detach()", [&] { (void)u.detach(); }},
       }) {
    const std::string m = error_message<std::invalid_argument>(call);
    EXPECT_TRUE(contains(m, name) && contains(m, "undefined")) << name << ": " << m;
  }
}

TEST(Undefined, OpsThrowNamingTheOp) {
  const Variable x(Tensor::ones({2, 3}), true), w(Tensor::ones({4, 3}), true), u;
  for (auto [op, call] : std::vector<std::pair<std::string, std::function<void()>>>{
           {"exp", [&] { ag::exp(u); }},
           {"add", [&] { ag::add(x, u); }},
           {"mul", [&] { ag::mul(u, x); }},
           {"mul_scalar", [&] { ag::mul_scalar(u, 2.0f); }},
           {"relu", [&] { ag::relu(u); }},
           {"sum_all", [&] { ag::sum_all(u); }},
           {"mean", [&] { ag::mean(u, 0); }},
           {"softmax", [&] { ag::softmax(u); }},
           {"matmul", [&] { ag::matmul(x, u); }},
           {"linear", [&] { ag::linear(x, u, Variable()); }},
           {"linear_residual", [&] { ag::linear_residual(x, w, Variable(), u); }},
           {"layer_norm", [&] { ag::layer_norm(x, u, u); }},
           {"reshape", [&] { ag::reshape(u, {6}); }},
           {"transpose", [&] { ag::transpose(u, 0, 1); }},
           {"slice", [&] { ag::slice(u, 0, 0, 1); }},
           {"concat", [&] { ag::concat({x, u}, 0); }},
           {"gather", [&] { ag::gather(u, 0, {0}, {1}); }},
       }) {
    const std::string m = error_message<std::invalid_argument>(call);
    EXPECT_TRUE(contains(m, op) && contains(m, "undefined")) << op << ": " << m;
  }
}

}  // namespace
