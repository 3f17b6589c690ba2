// autograd::batch_parallel: chunk by chunk, the same values as the function on the whole batch,
// the same gradients up to the order of the sums, and bit for bit the same on any thread count;
// the misuses it can see are refused by name.
#include <gtest/gtest.h>

#include <omp.h>

#include <stdexcept>
#include <vector>

#include "autograd/batch_parallel.h"
#include "autograd/functions.h"
#include "tensor/ops.h"
#include "tensor/random.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::contains;
using grevit::test::error_message;

namespace ag = grevit::autograd;
namespace T = grevit::tensor;
using ag::Variable;
using T::Tensor;

struct Problem {
  Variable x, w, b;
  Tensor weights;  // of the loss: sum(y * weights)
  explicit Problem(int64_t rows) {
    T::Rng rng(3);
    // Rows of 4 x 4 = 16 floats in and out: every chunk starts on a 64-byte line, as in a batch
    // of tokens, so chunked rows are the unchunked ones bit for bit.
    x = Variable(T::randn({rows, 4, 4}, rng), true);
    w = Variable(T::randn({4, 4}, rng), true);
    b = Variable(T::randn({4}, rng), true);
    weights = T::randn({rows, 4, 4}, rng);
  }
  // Row i of the result reads row i of the input only.
  Variable rows_fn(const Variable& in) const { return ag::tanh(ag::add(ag::matmul(in, w), b)); }
  Variable forward(int64_t chunk_rows) const {
    return ag::batch_parallel(x, {w, b}, chunk_rows, [this](const Variable& in) { return rows_fn(in); });
  }
  void backward(const Variable& y) const { ag::sum_all(ag::mul(y, Variable(weights))).backward(); }
  void zero() {
    x.zero_grad();
    w.zero_grad();
    b.zero_grad();
  }
};

bool bitwise_equal(const Tensor& a, const Tensor& b) {
  if (a.shape() != b.shape()) return false;
  for (int64_t i = 0; i < a.numel(); ++i)
    if (a.data()[i] != b.data()[i]) return false;
  return true;
}

TEST(BatchParallel, ChunksGiveTheWholeBatchsValuesAndItsGradients) {
  Problem p(11);
  const Variable direct = p.rows_fn(p.x);
  p.backward(direct);
  const Tensor dx = p.x.grad().clone(), dw = p.w.grad().clone(), db = p.b.grad().clone();
  p.zero();
  const Variable chunked = p.forward(3);  // chunks of 3, 3, 3 and 2 rows
  EXPECT_TRUE(bitwise_equal(chunked.value(), direct.value()));
  p.backward(chunked);
  EXPECT_TRUE(bitwise_equal(p.x.grad(), dx));  // a row's input gradient is computed in one chunk
  EXPECT_TRUE(T::allclose(p.w.grad(), dw, 1e-5f, 1e-5f)) << T::max_abs_diff(p.w.grad(), dw);
  EXPECT_TRUE(T::allclose(p.b.grad(), db, 1e-5f, 1e-5f)) << T::max_abs_diff(p.b.grad(), db);
}

TEST(BatchParallel, GradientsAreBitIdenticalOnOneAndTwoThreads) {
  const int saved = omp_get_max_threads();
  std::vector<Tensor> grads[2];
  for (int threads : {1, 2}) {
    omp_set_num_threads(threads);
    Problem p(13);
    p.backward(p.forward(2));
    grads[threads - 1] = {p.x.grad().clone(), p.w.grad().clone(), p.b.grad().clone()};
  }
  omp_set_num_threads(saved);
  for (size_t k = 0; k < 3; ++k) EXPECT_TRUE(bitwise_equal(grads[0][k], grads[1][k])) << k;
}

TEST(BatchParallel, WithoutGradModeTheResultIsAConstant) {
  Problem p(7);
  ag::NoGradGuard no_grad;
  const Variable y = p.forward(2);
  EXPECT_FALSE(y.requires_grad());
  EXPECT_TRUE(bitwise_equal(y.value(), p.rows_fn(p.x).value()));
}

TEST(BatchParallel, RowRangesBuildTheirOwnInputs) {
  Problem p(9);
  const Tensor input = p.x.value();
  const Variable y = ag::batch_parallel(9, {p.w, p.b}, 4, [&](int64_t r0, int64_t r1) {
    return p.rows_fn(Variable(input.rows(r0, r1)));
  });
  p.backward(y);
  const Tensor dw = p.w.grad().clone();
  p.zero();
  p.backward(p.rows_fn(Variable(input)));
  EXPECT_TRUE(T::allclose(dw, p.w.grad(), 1e-5f, 1e-5f));
}

TEST(BatchParallel, NestedCallsRunDirectly) {
  Problem p(6);
  int nested_chunks = 0;
  const Variable y = ag::batch_parallel(p.x, {p.w, p.b}, 2, [&](const Variable& in) {
    EXPECT_TRUE(ag::in_batch_parallel_chunk());
    return ag::batch_parallel(in, {p.w, p.b}, 1, [&](const Variable& inner) {
#pragma omp atomic
      ++nested_chunks;
      return p.rows_fn(inner);
    });
  });
  EXPECT_FALSE(ag::in_batch_parallel_chunk());
  EXPECT_EQ(nested_chunks, 3);  // once per outer chunk: the inner call did not split again
  EXPECT_TRUE(bitwise_equal(y.value(), p.rows_fn(p.x).value()));
}

TEST(BatchParallel, ARetainedGraphRunsItsChunksTwice) {
  Problem p(5);
  const Variable loss = ag::sum_all(ag::mul(p.forward(2), Variable(p.weights)));
  loss.backward({.retain_graph = true});
  const Tensor once = p.w.grad().clone();
  loss.backward();
  EXPECT_TRUE(T::allclose(p.w.grad(), T::mul_scalar(once, 2.0f), 1e-5f, 1e-5f));
  EXPECT_THROW(loss.backward(), std::logic_error);  // the second backward freed the chunks' graphs
}

TEST(BatchParallel, AParameterLeftOutIsRefusedByName) {
  Problem p(6);
  const Variable y = ag::batch_parallel(p.x, {p.w}, 2, [&](const Variable& in) { return p.rows_fn(in); });
  const std::string message = error_message<std::logic_error>([&] { p.backward(y); });
  EXPECT_TRUE(contains(message, "batch_parallel")) << message;
  EXPECT_TRUE(contains(message, "parameters")) << message;
  EXPECT_FALSE(p.w.has_grad());  // nothing was added
}

TEST(BatchParallel, AParameterChangedBeforeTheBackwardIsRefused) {
  Problem p(6);
  const Variable y = p.forward(2);
  p.w.update_in_place()[0] += 1.0f;  // an optimiser step between the forward and the backward
  const std::string message = error_message<std::logic_error>([&] { p.backward(y); });
  EXPECT_TRUE(contains(message, "batch_parallel")) << message;
  EXPECT_FALSE(p.w.has_grad());
  EXPECT_FALSE(p.x.has_grad());
}

TEST(BatchParallel, BadArgumentsAndFailingChunksAreReported) {
  Problem p(6);
  EXPECT_TRUE(contains(error_message<std::invalid_argument>([&] {
                         ag::batch_parallel(p.x, {}, 0, [](const Variable& in) { return in; });
                       }),
                       "chunk_rows"));
  EXPECT_TRUE(contains(error_message<T::ShapeError>([&] {
                         ag::batch_parallel(p.x, {}, 2, [](const Variable& in) { return ag::sum_all(in); });
                       }),
                       "keep dim 0"));
  EXPECT_TRUE(contains(error_message<std::runtime_error>([&] {
                         ag::batch_parallel(p.x, {}, 2, [](const Variable& in) -> Variable {
                           if (in.dim(0) == 2) throw std::runtime_error("chunk failed");
                           return in;
                         });
                       }),
                       "chunk failed"));
}

}  // namespace
