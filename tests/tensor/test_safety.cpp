// Undefined tensors are refused by name (never dereferenced), and the storage version counter
// that autograd checks: which calls count as writes, and that views share it.
#include <gtest/gtest.h>

#include <string>
#include <utility>
#include <vector>

#include "tensor/ops.h"
#include "tensor/tensor.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::error_message;

namespace T = grevit::tensor;
using T::ShapeError;
using T::Tensor;

TEST(Undefined, TensorAccessorsThrowNamingTheAccessor) {
  Tensor t;
  const Tensor& c = t;
  std::string m = error_message<ShapeError>([&] { (void)t.data(); });
  EXPECT_NE(m.find("data()"), std::string::npos) << m;
  EXPECT_NE(m.find("undefined"), std::string::npos) << m;
  EXPECT_NE(error_message<ShapeError>([&] { (void)c.data(); }).find("undefined"), std::string::npos);
  EXPECT_NE(error_message<ShapeError>([&] { (void)c.item(); }).find("item()"), std::string::npos);
  EXPECT_NE(error_message<ShapeError>([&] { (void)c.clone(); }).find("clone()"), std::string::npos);
  EXPECT_NE(error_message<ShapeError>([&] { (void)c.reshape({1}); }).find("reshape()"), std::string::npos);
  EXPECT_NE(error_message<ShapeError>([&] { (void)c.rows(0, 0); }).find("rows()"), std::string::npos);
}

TEST(Undefined, OpsThrowNamingTheOp) {
  const Tensor x = Tensor::ones({2, 3}), u;
  auto expect_names = [](const std::string& op, const std::string& message) {
    EXPECT_NE(message.find(op), std::string::npos) << message;
    EXPECT_NE(message.find("undefined"), std::string::npos) << message;
  };
  expect_names("add", error_message<ShapeError>([&] { T::add(x, u); }));
  expect_names("exp", error_message<ShapeError>([&] { T::exp(u); }));
  expect_names("matmul", error_message<ShapeError>([&] { T::matmul(u, x); }));
  expect_names("softmax_backward", error_message<ShapeError>([&] { T::softmax_backward(x, u); }));
  expect_names("log_softmax_backward", error_message<ShapeError>([&] { T::log_softmax_backward(x, u); }));
  expect_names("linear", error_message<ShapeError>([&] { T::linear(x, u, Tensor()); }));
  expect_names("linear_backward", error_message<ShapeError>([&] { T::linear_backward(x, Tensor::ones({4, 3}), u, true, true); }));
  expect_names("layer_norm", error_message<ShapeError>([&] { T::layer_norm(x, u, Tensor::zeros({3}), 1e-5f); }));
  expect_names("layer_norm_backward", error_message<ShapeError>([&] {
    T::layer_norm_backward(x, Tensor::ones({3}), Tensor::zeros({2}), Tensor::ones({2}), u);
  }));
  expect_names("allclose", error_message<ShapeError>([&] { T::allclose(u, u); }));
  expect_names("max_abs_diff", error_message<ShapeError>([&] { T::max_abs_diff(u, u); }));
}





TEST(Version, NonConstDataCountsAsAWriteConstDataDoesNot) {
  Tensor t = Tensor::zeros({4});
  const uint64_t v0 = t.version();
  (void)std::as_const(t).data();
  (void)t.to_vector();
  (void)t.clone();
  EXPECT_EQ(t.version(), v0);
  t.data()[0] = 1.0f;
  EXPECT_EQ(t.version(), v0 + 1);
  EXPECT_NE(error_message<ShapeError>([] { (void)Tensor().version(); }).find("version()"), std::string::npos);
}

TEST(Version, ViewsShareTheCounterAndClonesDoNot) {
  Tensor t = Tensor::zeros({2, 3});
  Tensor r = t.reshape({6}), row = t.rows(1, 2), copy = t.clone();
  const uint64_t v0 = t.version(), c0 = copy.version();
  row.data()[0] = 2.0f;  // a write through one view is seen by every view of the buffer
  EXPECT_EQ(t.version(), v0 + 1);
  EXPECT_EQ(r.version(), v0 + 1);
  EXPECT_EQ(copy.version(), c0);
  EXPECT_EQ(copy.to_vector()[3], 0.0f);
}

TEST(Version, InPlaceOpsBumpTheirDestination) {
  Tensor dst = Tensor::zeros({2, 4});
  const Tensor src = Tensor::ones({2, 2});
  const uint64_t d0 = dst.version(), s0 = src.version();
  T::copy_into_slice(dst, 1, 1, src);
  EXPECT_GT(dst.version(), d0);
  EXPECT_EQ(src.version(), s0);
}

TEST(Version, OutOfPlaceOpsLeaveTheirInputsAlone) {
  Tensor a = Tensor::ones({3, 4}), b = Tensor::ones({4, 2});
  const uint64_t a0 = a.version(), b0 = b.version();
  (void)T::matmul(a, b);
  (void)T::linear(a, T::transpose(b, 0, 1), Tensor(), Tensor::zeros({3, 2}));
  (void)T::softmax(a);
  (void)T::layer_norm(a, Tensor::ones({4}), Tensor::zeros({4}), 1e-5f);
  EXPECT_EQ(a.version(), a0);
  EXPECT_EQ(b.version(), b0);
}

}  // namespace
