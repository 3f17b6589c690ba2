// Tensor construction, views, copies, shape errors, the caching allocator and the Rng.
#include "tensor/tensor.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "tensor/ops.h"
#include "tensor/random.h"
#include "tests/expect_error.h"

namespace {

using grevit::test::error_message;

using grevit::tensor::Rng;
using grevit::tensor::Shape;
using grevit::tensor::ShapeError;
using grevit::tensor::Tensor;

TEST(Tensor, DefaultIsUndefined) {
  Tensor t;
  EXPECT_FALSE(t.defined());
  EXPECT_TRUE(t.to_vector().empty());
}

TEST(Tensor, FactoriesFillValuesAndShape) {
  Tensor z = Tensor::zeros({2, 3});
  EXPECT_TRUE(z.defined());
  EXPECT_EQ(z.shape(), (Shape{2, 3}));
  EXPECT_EQ(z.ndim(), 2);
  EXPECT_EQ(z.numel(), 6);
  for (float v : z.to_vector()) EXPECT_EQ(v, 0.0f);

  Tensor f = Tensor::full({4}, 2.5f);
  for (float v : f.to_vector()) EXPECT_EQ(v, 2.5f);
  for (float v : Tensor::ones({3, 1}).to_vector()) EXPECT_EQ(v, 1.0f);

  Tensor s = Tensor::scalar(-3.0f);
  EXPECT_EQ(s.ndim(), 0);
  EXPECT_EQ(s.numel(), 1);
  EXPECT_EQ(s.item(), -3.0f);

  Tensor v = Tensor::from_vector({2, 2}, {1, 2, 3, 4});
  EXPECT_EQ(v.to_vector(), (std::vector<float>{1, 2, 3, 4}));
  EXPECT_EQ(v.dim(0), 2);
  EXPECT_EQ(v.dim(-1), 2);

  Tensor e = Tensor::empty({0, 5});
  EXPECT_EQ(e.numel(), 0);
  EXPECT_EQ(e.dim(1), 5);
}

TEST(Tensor, ShapeStringAndNumel) {
  EXPECT_EQ(grevit::tensor::shape_string({}), "[]");
  EXPECT_EQ(grevit::tensor::shape_string({2, 3, 4}), "[2, 3, 4]");
  EXPECT_EQ(grevit::tensor::shape_numel({}), 1);
  EXPECT_EQ(grevit::tensor::shape_numel({2, 3, 4}), 24);
  EXPECT_EQ(grevit::tensor::shape_numel({2, 0}), 0);
}

TEST(Tensor, ShapeNumelRefusesCountsThatOverflow) {
  using grevit::tensor::shape_numel;
  // 2^62 elements: the element count fits int64, its byte count (x4) does not.
  EXPECT_THROW(shape_numel({int64_t{1} << 62}), grevit::tensor::ShapeError);
  // A product that wraps int64 to a small number (2^32 * 2^32 = 0 mod 2^64).
  EXPECT_THROW(shape_numel({int64_t{1} << 32, int64_t{1} << 32}), grevit::tensor::ShapeError);
  EXPECT_THROW(Tensor::empty({int64_t{1} << 40, int64_t{1} << 40}), grevit::tensor::ShapeError);
  // The largest allowed count, and a zero dimension after a huge one.
  EXPECT_EQ(shape_numel({grevit::tensor::kMaxNumel}), grevit::tensor::kMaxNumel);
  EXPECT_EQ(shape_numel({int64_t{1} << 62, 0}), 0);
}

TEST(Tensor, ShapeErrorsNameTheShapes) {
  std::string m = error_message<ShapeError>([] { Tensor::from_vector({2, 3}, {1, 2, 3}); });
  EXPECT_NE(m.find("[2, 3]"), std::string::npos) << m;
  EXPECT_NE(m.find("got 3"), std::string::npos) << m;

  m = error_message<ShapeError>([] { Tensor::zeros({2, -1}); });
  EXPECT_NE(m.find("negative"), std::string::npos) << m;

  Tensor t = Tensor::zeros({2, 3});
  m = error_message<ShapeError>([&] { (void)t.dim(2); });
  EXPECT_NE(m.find("[2, 3]"), std::string::npos) << m;
  m = error_message<ShapeError>([&] { (void)t.dim(-3); });
  EXPECT_NE(m.find("-3"), std::string::npos) << m;

  m = error_message<ShapeError>([&] { (void)t.item(); });
  EXPECT_NE(m.find("item"), std::string::npos) << m;

  m = error_message<ShapeError>([&] { (void)t.reshape({4, 2}); });
  EXPECT_NE(m.find("[2, 3]"), std::string::npos) << m;
  EXPECT_NE(m.find("[4, 2]"), std::string::npos) << m;
  m = error_message<ShapeError>([&] { (void)t.reshape({-1, -1}); });
  EXPECT_NE(m.find("-1"), std::string::npos) << m;
  m = error_message<ShapeError>([&] { (void)t.reshape({-1, 4}); });
  EXPECT_NE(m.find("cannot reshape"), std::string::npos) << m;

  m = error_message<ShapeError>([&] { (void)t.rows(1, 3); });
  EXPECT_NE(m.find("rows(1, 3)"), std::string::npos) << m;
  m = error_message<ShapeError>([&] { (void)t.rows(2, 1); });
  EXPECT_NE(m.find("[2, 3]"), std::string::npos) << m;
  m = error_message<ShapeError>([] { (void)Tensor::scalar(1.0f).rows(0, 1); });
  EXPECT_NE(m.find("rows"), std::string::npos) << m;
}

TEST(Tensor, ReshapeIsAViewSharingStorage) {
  Tensor t = Tensor::from_vector({2, 3}, {0, 1, 2, 3, 4, 5});
  Tensor r = t.reshape({3, -1});
  EXPECT_EQ(r.shape(), (Shape{3, 2}));
  EXPECT_TRUE(r.shares_storage_with(t));
  EXPECT_EQ(r.data(), t.data());
  r.data()[4] = 40.0f;
  EXPECT_EQ(t.data()[4], 40.0f);
  EXPECT_EQ(t.reshape({6}).shape(), (Shape{6}));
  EXPECT_EQ(t.reshape({1, 6, 1}).shape(), (Shape{1, 6, 1}));
  EXPECT_EQ(Tensor::scalar(2.0f).reshape({1, 1}).item(), 2.0f);
}

TEST(Tensor, RowsIsAViewSharingStorage) {
  Tensor t = Tensor::from_vector({3, 2, 2}, {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11});
  Tensor r = t.rows(1, 3);
  EXPECT_EQ(r.shape(), (Shape{2, 2, 2}));
  EXPECT_EQ(r.numel(), 8);
  EXPECT_TRUE(r.shares_storage_with(t));
  EXPECT_EQ(r.to_vector(), (std::vector<float>{4, 5, 6, 7, 8, 9, 10, 11}));
  r.data()[0] = -4.0f;
  EXPECT_EQ(t.data()[4], -4.0f);
  // A view of a view keeps the offsets adding up; an empty range is allowed.
  Tensor rr = r.rows(1, 2);
  EXPECT_EQ(rr.to_vector(), (std::vector<float>{8, 9, 10, 11}));
  EXPECT_EQ(t.rows(2, 2).numel(), 0);
  // Reshaping a rows view keeps its offset.
  EXPECT_EQ(t.rows(2, 3).reshape({4}).to_vector(), (std::vector<float>{8, 9, 10, 11}));
  // The view keeps the buffer alive.
  EXPECT_GE(t.storage_use_count(), 3);
}

TEST(Tensor, CloneIsIndependent) {
  Tensor t = Tensor::from_vector({2, 2}, {1, 2, 3, 4});
  Tensor c = t.clone();
  EXPECT_FALSE(c.shares_storage_with(t));
  EXPECT_EQ(c.shape(), t.shape());
  EXPECT_EQ(c.to_vector(), t.to_vector());
  c.data()[0] = 100.0f;
  EXPECT_EQ(t.data()[0], 1.0f);
  t.data()[3] = -1.0f;
  EXPECT_EQ(c.data()[3], 4.0f);
  // Cloning a view copies only the view.
  Tensor v = t.rows(1, 2).clone();
  EXPECT_EQ(v.to_vector(), (std::vector<float>{3, -1}));
}

TEST(Tensor, BuffersAreAligned) {
  for (int n : {1, 3, 17, 1000}) {
    Tensor t = Tensor::empty({n});
    EXPECT_EQ(reinterpret_cast<uintptr_t>(t.data()) % 64, 0u);
  }
}

TEST(Allocator, ReusesBuffersOfTheSameSize) {
  // An unusual size so no other test's cached buffer interferes.
  const Shape shape{7, 13, 11};
  grevit::tensor::release_cached_buffers();
  {
    Tensor first = Tensor::zeros(shape);
    first.data()[0] = 1.0f;
  }  // back to the cache
  const auto before = grevit::tensor::allocator_stats();
  EXPECT_GT(before.cached_bytes, 0);
  Tensor again = Tensor::zeros(shape);
  const auto after = grevit::tensor::allocator_stats();
  EXPECT_EQ(after.cache_hits, before.cache_hits + 1);
  EXPECT_EQ(after.fresh_allocations, before.fresh_allocations);
  EXPECT_LT(after.cached_bytes, before.cached_bytes);

  // Two live tensors of that size need a second buffer from the system.
  Tensor other = Tensor::empty(shape);
  EXPECT_EQ(grevit::tensor::allocator_stats().fresh_allocations, after.fresh_allocations + 1);
}

TEST(Allocator, ReleaseEmptiesTheCache) {
  { Tensor t = Tensor::zeros({5, 5, 5, 3}); }
  EXPECT_GT(grevit::tensor::allocator_stats().cached_bytes, 0);
  grevit::tensor::release_cached_buffers();
  EXPECT_EQ(grevit::tensor::allocator_stats().cached_bytes, 0);
  const auto before = grevit::tensor::allocator_stats();
  Tensor t = Tensor::zeros({5, 5, 5, 3});
  EXPECT_EQ(grevit::tensor::allocator_stats().fresh_allocations, before.fresh_allocations + 1);
}

TEST(Rng, SameSeedSameStream) {
  Rng a(42), b(42), c(43);
  bool differs = false;
  for (int i = 0; i < 100; ++i) {
    const uint64_t x = a.next_u64();
    EXPECT_EQ(x, b.next_u64());
    differs = differs || x != c.next_u64();
  }
  EXPECT_TRUE(differs);
  Rng d(5), e(5);
  Tensor x = grevit::tensor::randn({10, 10}, d);
  Tensor y = grevit::tensor::randn({10, 10}, e);
  EXPECT_EQ(x.to_vector(), y.to_vector());
  // Reseeding restarts the stream.
  d.seed_with(5);
  EXPECT_EQ(grevit::tensor::randn({10, 10}, d).to_vector(), x.to_vector());
}

TEST(Rng, StateRoundTrip) {
  Rng a(9);
  for (int i = 0; i < 10; ++i) a.next_u64();
  const Rng::State st = a.state();
  std::vector<uint64_t> expect;
  for (int i = 0; i < 20; ++i) expect.push_back(a.next_u64());
  Rng b(1234);
  b.set_state(st);
  for (int i = 0; i < 20; ++i) EXPECT_EQ(b.next_u64(), expect[static_cast<size_t>(i)]);
}

TEST(Rng, UniformInRangeAndSpread) {
  Rng rng(1);
  double sum = 0.0;
  for (int i = 0; i < 20000; ++i) {
    const float u = rng.uniform();
    ASSERT_GE(u, 0.0f);
    ASSERT_LT(u, 1.0f);
    sum += u;
  }
  EXPECT_NEAR(sum / 20000.0, 0.5, 0.01);

  Tensor t = grevit::tensor::uniform({4000}, rng, -2.0f, 3.0f);
  float lo = 1e9f, hi = -1e9f;
  for (float v : t.to_vector()) {
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  EXPECT_GE(lo, -2.0f);
  EXPECT_LT(hi, 3.0f);
  EXPECT_LT(lo, -1.9f);
  EXPECT_GT(hi, 2.9f);

  std::vector<int> counts(7, 0);
  for (int i = 0; i < 7000; ++i) {
    const uint64_t k = rng.below(7);
    ASSERT_LT(k, 7u);
    ++counts[k];
  }
  for (int c : counts) EXPECT_NEAR(c, 1000, 150);
  EXPECT_EQ(rng.below(1), 0u);
}

TEST(Rng, NormalMeanAndVariance) {
  Rng rng(3);
  Tensor t = grevit::tensor::randn({50000}, rng, 2.0f);
  double s = 0.0, s2 = 0.0;
  for (float v : t.to_vector()) {
    ASSERT_TRUE(std::isfinite(v));
    s += v;
    s2 += static_cast<double>(v) * v;
  }
  const double mean = s / 50000.0, var = s2 / 50000.0 - mean * mean;
  EXPECT_NEAR(mean, 0.0, 0.05);
  EXPECT_NEAR(var, 4.0, 0.15);
}

}  // namespace
