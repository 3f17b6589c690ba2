// The library ops of tensor/indexing.h, negative slice ends, the operators, printing and
// multinomial sampling, each against hand-computed values.
#include "tensor/indexing.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "tensor/random.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::contains;
using grevit::test::error_message;

namespace T = grevit::tensor;
using T::Rng;
using T::Shape;
using T::ShapeError;
using T::Tensor;

Tensor iota(const Shape& shape) {
  Tensor t = Tensor::empty(shape);
  for (int64_t i = 0; i < t.numel(); ++i) t.data()[i] = static_cast<float>(i);
  return t;
}

void expect_values(const Tensor& t, const Shape& shape, const std::vector<float>& values, float tol = 1e-6f) {
  ASSERT_EQ(t.shape(), shape) << T::shape_string(t.shape()) << " vs " << T::shape_string(shape);
  ASSERT_EQ(t.numel(), static_cast<int64_t>(values.size()));
  for (int64_t i = 0; i < t.numel(); ++i)
    EXPECT_NEAR(t.data()[i], values[static_cast<size_t>(i)], tol) << "element " << i;
}

TEST(Permute, MovesEveryDimension) {
  const Tensor a = iota({2, 3, 4});  // a[i][j][k] = 12 i + 4 j + k
  const Tensor p = T::permute(a, {2, 0, 1});
  ASSERT_EQ(p.shape(), (Shape{4, 2, 3}));
  for (int k = 0; k < 4; ++k)
    for (int i = 0; i < 2; ++i)
      for (int j = 0; j < 3; ++j) EXPECT_EQ(p.data()[(k * 2 + i) * 3 + j], 12 * i + 4 * j + k);
  EXPECT_EQ(p.data()[(1 * 2 + 0) * 3 + 2], 9.0f);  // p[1][0][2] = a[0][2][1]
  // Negative entries, the identity, the inverse, and a matrix's transpose.
  EXPECT_TRUE(T::allclose(T::permute(a, {-1, 0, 1}), p));
  EXPECT_TRUE(T::allclose(T::permute(a, {0, 1, 2}), a));
  EXPECT_TRUE(T::allclose(T::permute(p, T::inverse_permutation({2, 0, 1})), a));
  const Tensor m = iota({2, 3});
  EXPECT_TRUE(T::allclose(T::permute(m, {1, 0}), T::transpose(m, 0, 1)));
}

TEST(Permute, RefusesANonPermutation) {
  std::string m = error_message<ShapeError>([] { T::permute(iota({2, 3}), {0, 0}); });
  EXPECT_TRUE(contains(m, "twice")) << m;
  m = error_message<ShapeError>([] { T::permute(iota({2, 3}), {0}); });
  EXPECT_TRUE(contains(m, "permute") && contains(m, "[2, 3]")) << m;
  EXPECT_THROW(T::permute(iota({2, 3}), {0, 2}), ShapeError);
}

TEST(IndexSelect, PicksAndRepeatsAlongADimension) {
  expect_values(T::index_select(iota({3, 2}), 0, {2, 0, 2}), {3, 2}, {4, 5, 0, 1, 4, 5});
  expect_values(T::index_select(iota({2, 3}), 1, {2, 1}), {2, 2}, {2, 1, 5, 4});
  expect_values(T::index_select(iota({2, 3}), -1, {}), {2, 0}, {});
  const std::string m = error_message<ShapeError>([] { T::index_select(iota({2, 3}), 1, {0, 3}); });
  EXPECT_TRUE(contains(m, "index_select") && contains(m, "index 3") && contains(m, "[0, 3)")) << m;
  EXPECT_THROW(T::index_select(iota({2, 3}), 1, {-1}), ShapeError);
}

TEST(IndexSelect, IndexAddIsItsAdjoint) {
  // Repeated indices add up; untouched rows stay zero.
  expect_values(T::index_add({3, 2}, 0, {2, 0, 2}, Tensor::ones({3, 2})), {3, 2}, {1, 1, 0, 0, 2, 2});
  expect_values(T::index_add({2, 3}, 1, {2, 2}, iota({2, 2})), {2, 3}, {0, 0, 1, 0, 0, 5});
  EXPECT_THROW(T::index_add({3, 2}, 0, {0, 1}, Tensor::ones({3, 2})), ShapeError);  // 2 indices, 3 rows
}

TEST(Comparisons, BroadcastAndGiveOnesAndZeros) {
  const Tensor a = Tensor::from_vector({2, 2}, {1, 2, 3, 4});
  const Tensor b = Tensor::from_vector({2}, {1, 4});
  expect_values(T::greater(a, b), {2, 2}, {0, 0, 1, 0});
  expect_values(T::less(a, b), {2, 2}, {0, 1, 0, 0});
  expect_values(T::equal(a, b), {2, 2}, {1, 0, 0, 1});
  EXPECT_THROW(T::greater(a, Tensor::zeros({3})), ShapeError);
}

TEST(Where, PicksEitherSideWithoutMixingThem) {
  const Tensor cond = Tensor::from_vector({2, 1}, {1, 0});
  expect_values(T::where(cond, iota({2, 3}), Tensor::scalar(-1.0f)), {2, 3}, {0, 1, 2, -1, -1, -1});
  // An infinity on the side not taken leaves no NaN (as cond * a + (1 - cond) * b would).
  const float inf = std::numeric_limits<float>::infinity();
  const Tensor w = T::where(cond, iota({2, 3}), Tensor::full({2, 3}, inf));
  expect_values(T::slice(w, 0, 0, 1), {1, 3}, {0, 1, 2});
  EXPECT_EQ(w.data()[3], inf);
  // All three broadcast: [3] condition, [2, 1] and [] values.
  expect_values(T::where(Tensor::from_vector({3}, {0, 1, 0}), Tensor::from_vector({2, 1}, {5, 6}), Tensor::scalar(0)),
                {2, 3}, {0, 5, 0, 0, 6, 0});
  EXPECT_THROW(T::where(Tensor::ones({3}), Tensor::ones({2}), Tensor::ones({3})), ShapeError);
}

TEST(Min, ValuesAndFirstIndices) {
  const Tensor a = Tensor::from_vector({2, 3}, {3, 1, 2, 0, 5, 0});
  T::MaxResult r = T::min(a, 1);
  expect_values(r.values, {2}, {1, 0});
  EXPECT_EQ(r.indices, (std::vector<int64_t>{1, 0}));
  r = T::min(a, 0, true);
  expect_values(r.values, {1, 3}, {0, 1, 0});
  EXPECT_EQ(r.indices, (std::vector<int64_t>{1, 0, 1}));
}

TEST(SoftmaxAlongAnAxis, NormalisesThatAxis) {
  // Columns {0, ln 3} and {0, 0}: softmax over dim 0 gives {1/4, 3/4} and {1/2, 1/2}.
  const Tensor a = Tensor::from_vector({2, 2}, {0, 0, std::log(3.0f), 0});
  expect_values(T::softmax(a, 0), {2, 2}, {0.25f, 0.5f, 0.75f, 0.5f});
  expect_values(T::log_softmax(a, 0), {2, 2}, {std::log(0.25f), std::log(0.5f), std::log(0.75f), std::log(0.5f)});
  // The last axis is the masked softmax of ops.h.
  const Tensor x = iota({2, 3, 4});
  EXPECT_TRUE(T::allclose(T::softmax(x, -1), T::softmax(x)));
  const Tensor s1 = T::softmax(x, 1);
  const Tensor sums = T::sum(s1, 1);
  for (float v : sums.to_vector()) EXPECT_NEAR(v, 1.0f, 1e-6f);
  EXPECT_THROW(T::softmax(x, 3), ShapeError);
}

// Reference: one 2-D matmul per output batch entry, with the broadcast index worked out by hand.
TEST(BroadcastMatmul, MatchesAPerBatchProduct) {
  Rng rng(3);
  const Tensor a = T::randn({2, 1, 3, 4}, rng), b = T::randn({3, 4, 5}, rng);
  const Tensor c = T::broadcast_matmul(a, b);
  ASSERT_EQ(c.shape(), (Shape{2, 3, 3, 5}));
  for (int64_t i = 0; i < 2; ++i)
    for (int64_t j = 0; j < 3; ++j) {
      const Tensor ai = a.reshape({2, 3, 4}).rows(i, i + 1).reshape({3, 4});
      const Tensor bj = b.rows(j, j + 1).reshape({4, 5});
      const Tensor cij = c.reshape({6, 3, 5}).rows(i * 3 + j, i * 3 + j + 1).reshape({3, 5});
      EXPECT_TRUE(T::allclose(cij, T::matmul(ai, bj), 1e-5f, 1e-5f)) << i << ", " << j;
    }
  // Transposed operands give the same as transposing first.
  const Tensor at = T::permute(a, {0, 1, 3, 2}), bt = T::permute(b, {0, 2, 1});
  EXPECT_TRUE(T::allclose(T::broadcast_matmul(at, bt, true, true), c, 1e-5f, 1e-5f));
  EXPECT_TRUE(T::allclose(T::broadcast_matmul(at, b, true, false), c, 1e-5f, 1e-5f));
  // 2-D x 4-D: the matrix is shared by every batch entry.
  const Tensor m = T::randn({3, 4}, rng), d = T::randn({2, 2, 4, 5}, rng);
  const Tensor md = T::broadcast_matmul(m, d);
  ASSERT_EQ(md.shape(), (Shape{2, 2, 3, 5}));
  EXPECT_TRUE(T::allclose(md.reshape({4, 3, 5}).rows(3, 4).reshape({3, 5}),
                          T::matmul(m, d.reshape({4, 4, 5}).rows(3, 4).reshape({4, 5})), 1e-5f, 1e-5f));
  // Two matrices: the plain product, by hand.
  expect_values(T::broadcast_matmul(Tensor::from_vector({2, 2}, {1, 2, 3, 4}), Tensor::from_vector({2, 1}, {5, 6})),
                {2, 1}, {17, 39});
}

TEST(BroadcastMatmul, RefusesMismatches) {
  std::string m = error_message<ShapeError>([] { T::broadcast_matmul(Tensor::zeros({3}), Tensor::zeros({3, 2})); });
  EXPECT_TRUE(contains(m, "two dimensions")) << m;
  m = error_message<ShapeError>([] { T::broadcast_matmul(Tensor::zeros({2, 2, 3}), Tensor::zeros({2, 2, 2})); });
  EXPECT_TRUE(contains(m, "do not match")) << m;
  EXPECT_THROW(T::broadcast_matmul(Tensor::zeros({2, 2, 3}), Tensor::zeros({3, 3, 2})), ShapeError);  // batches 2, 3
}

TEST(Slice, NegativeEndsCountFromTheEnd) {
  const Tensor x = iota({2, 3});
  expect_values(T::slice(x, 1, -2, -1), {2, 1}, {1, 4});
  expect_values(T::slice(x, 1, -2, 3), {2, 2}, {1, 2, 4, 5});
  expect_values(T::slice(x, 0, -1, 2), {1, 3}, {3, 4, 5});
  const std::string m = error_message<ShapeError>([&] { T::slice(x, 1, -4, 2); });
  EXPECT_TRUE(contains(m, "[-4, 2)")) << m;  // the range as given
}

TEST(Operators, ScalarsOnEitherSide) {
  const Tensor a = Tensor::from_vector({3}, {1, 2, 4});
  expect_values(a + 1.0f, {3}, {2, 3, 5});
  expect_values(1.0f + a, {3}, {2, 3, 5});
  expect_values(a - 1.0f, {3}, {0, 1, 3});
  expect_values(1.0f - a, {3}, {0, -1, -3});
  expect_values(a * 0.5f, {3}, {0.5f, 1, 2});
  expect_values(0.5f * a, {3}, {0.5f, 1, 2});
  expect_values(a / 2.0f, {3}, {0.5f, 1, 2});
  expect_values(2.0f / a, {3}, {2, 1, 0.5f});
  expect_values(a * a - a / a + (-a), {3}, {-1, 1, 11});
}

TEST(Item, OneElementOnly) {
  EXPECT_EQ(Tensor::from_vector({1, 1}, {2.5f}).item(), 2.5f);
  const std::string m = error_message<ShapeError>([] { (void)Tensor::zeros({2}).item(); });
  EXPECT_TRUE(contains(m, "one element") && contains(m, "[2]")) << m;
}

std::string printed(const Tensor& t) {
  std::ostringstream os;
  os << t;
  return os.str();
}

TEST(Printing, ShapeAndNestedValuesAbbreviated) {
  EXPECT_EQ(printed(iota({2, 3})), "Tensor[2, 3] {{0, 1, 2}, {3, 4, 5}}");
  EXPECT_EQ(printed(Tensor::scalar(2.5f)), "Tensor[] 2.5");
  EXPECT_EQ(printed(iota({10})), "Tensor[10] {0, 1, 2, ..., 7, 8, 9}");
  EXPECT_EQ(printed(Tensor::zeros({2, 0})), "Tensor[2, 0] {{}, {}}");
  EXPECT_EQ(printed(Tensor()), "Tensor(undefined)");
  // A large tensor stays short: a million elements show 6 x 6.
  const std::string big = printed(iota({1000, 1000}));
  EXPECT_LT(big.size(), 400u) << big;
  EXPECT_TRUE(contains(big, "{999000, 999001, 999002, ..., 999997, 999998, 999999}}")) << big;
  EXPECT_TRUE(contains(printed(iota({7, 8})), "{48, 49, 50, ..., 53, 54, 55}}"));
}

TEST(Multinomial, SeededAndProportional) {
  const Tensor w = Tensor::from_vector({2}, {1, 3});
  Rng r1(5), r2(5);
  const std::vector<int64_t> a = T::multinomial(w, 20000, r1), b = T::multinomial(w, 20000, r2);
  EXPECT_EQ(a, b);  // same seed, same draws
  int64_t ones = 0;
  for (int64_t v : a) ones += v;
  EXPECT_NEAR(static_cast<double>(ones) / 20000.0, 0.75, 0.015);
  // Zero-weight categories are never drawn; rows draw separately.
  Rng rng(6);
  const std::vector<int64_t> rows = T::multinomial(Tensor::from_vector({2, 3}, {0, 1, 0, 0, 0, 2}), 50, rng);
  ASSERT_EQ(rows.size(), 100u);
  for (size_t i = 0; i < 50; ++i) EXPECT_EQ(rows[i], 1);
  for (size_t i = 50; i < 100; ++i) EXPECT_EQ(rows[i], 2);
}

TEST(Multinomial, WithoutReplacementDrawsDistinctCategories) {
  Rng rng(7);
  const std::vector<int64_t> d = T::multinomial(Tensor::from_vector({5}, {1, 2, 0, 3, 4}), 4, rng, false);
  EXPECT_EQ(std::set<int64_t>(d.begin(), d.end()), (std::set<int64_t>{0, 1, 3, 4}));
  const std::string m = error_message<ShapeError>(
      [&] { T::multinomial(Tensor::from_vector({5}, {1, 2, 0, 3, 4}), 5, rng, false); });
  EXPECT_TRUE(contains(m, "only 4 positive")) << m;
}

TEST(Multinomial, RefusesBadWeights) {
  Rng rng(8);
  std::string m = error_message<ShapeError>([&] { T::multinomial(Tensor::from_vector({2}, {1, -1}), 1, rng); });
  EXPECT_TRUE(contains(m, "non-negative") && contains(m, "column 1")) << m;
  m = error_message<ShapeError>([&] { T::multinomial(Tensor::zeros({3}), 1, rng); });
  EXPECT_TRUE(contains(m, "sum to zero")) << m;
  EXPECT_THROW(T::multinomial(Tensor::from_vector({2}, {1, NAN}), 1, rng), ShapeError);
  EXPECT_THROW(T::multinomial(Tensor::zeros({1, 1, 2}), 1, rng), ShapeError);
}

}  // namespace
