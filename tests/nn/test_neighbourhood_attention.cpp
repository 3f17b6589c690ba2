// The grid-neighbourhood attention module and block against the dense masked reference module,
// forward and gradients, plus finite-difference checks through autograd.
#include <gtest/gtest.h>

#include <cmath>

#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "nn/attention.h"
#include "nn/neighbourhood_attention.h"
#include "tensor/ops.h"

namespace {

using namespace grevit;
using autograd::Variable;
using tensor::Tensor;

Tensor neighbourhood_mask(int X, int Y, int radius) {
  const int N = X * Y;
  Tensor m = Tensor::zeros({N, N});
  for (int n = 0; n < N; ++n)
    for (int k = 0; k < N; ++k)
      if (std::abs(n / Y - k / Y) <= radius && std::abs(n % Y - k % Y) <= radius) m.data()[n * N + k] = 1.0f;
  return m;
}

struct Case {
  int X, Y, radius, heads, head_dim;
};

class ModuleVsDense : public ::testing::TestWithParam<Case> {};

TEST_P(ModuleVsDense, ForwardAndGradientsMatch) {
  const Case c = GetParam();
  const int64_t d = c.heads * c.head_dim, N = c.X * c.Y, B = 3;
  tensor::Rng rng(11);
  nn::NeighbourhoodAttention fused(d, c.heads, c.radius, rng);
  nn::DenseMaskedSelfAttention dense(d, c.heads, rng);
  dense.copy_parameters_from(fused);  // same names and qkv layout
  const Tensor x0 = tensor::randn({B, N, d}, rng);
  const Tensor dy = tensor::randn({B, N, d}, rng);

  Variable xf(x0.clone(), true), xd(x0.clone(), true);
  Variable yf = fused.forward(xf, c.X, c.Y);
  Variable yd = dense.forward(xd, neighbourhood_mask(c.X, c.Y, c.radius));
  EXPECT_TRUE(tensor::allclose(yf.value(), yd.value(), 1e-4f, 1e-5f)) << tensor::max_abs_diff(yf.value(), yd.value());
  yf.backward(dy);
  yd.backward(dy);
  EXPECT_TRUE(tensor::allclose(xf.grad(), xd.grad(), 1e-3f, 1e-5f)) << tensor::max_abs_diff(xf.grad(), xd.grad());
  const auto pf = fused.named_parameters(), pd = dense.named_parameters();
  ASSERT_EQ(pf.size(), pd.size());
  for (size_t i = 0; i < pf.size(); ++i)
    EXPECT_TRUE(tensor::allclose(pf[i].second.grad(), pd[i].second.grad(), 1e-3f, 1e-4f))
        << pf[i].first << " " << tensor::max_abs_diff(pf[i].second.grad(), pd[i].second.grad());
}

INSTANTIATE_TEST_SUITE_P(Grids, ModuleVsDense,
                         ::testing::Values(Case{1, 1, 1, 2, 4}, Case{2, 3, 1, 2, 4}, Case{4, 4, 1, 4, 16},
                                           Case{7, 7, 2, 4, 8}, Case{10, 10, 1, 4, 16}, Case{10, 10, 2, 2, 5}));

TEST(NeighbourhoodAttention, CoreGradientMatchesFiniteDifferences) {
  const auto grid = nn::grid_neighbourhood(3, 4, 1);
  tensor::Rng rng(5);
  const Tensor qkv = tensor::randn({2, 12, 3 * 2 * 3}, rng);
  auto f = [&](const std::vector<Variable>& in) { return nn::neighbourhood_attention(in[0], *grid, 2); };
  const auto r = autograd::gradcheck(f, {qkv});
  EXPECT_TRUE(r.ok) << r.message;
}

TEST(GridTransformerBlock, GradientsMatchFiniteDifferences) {
  tensor::Rng rng(9);
  nn::GridTransformerBlock block(8, 2, 16, 1, rng);
  const Tensor x = tensor::randn({2, 9, 8}, rng);
  auto f = [&](const std::vector<Variable>& in) { return block.forward(in[0], 3, 3); };
  const auto r = autograd::gradcheck(f, {x});
  EXPECT_TRUE(r.ok) << r.message;
  // Parameters too.
  const auto rp = autograd::gradcheck_parameters([&] { return block.forward(Variable(x), 3, 3); }, block.parameters(),
                                                 {}, 6);
  EXPECT_TRUE(rp.ok) << rp.message;
}

TEST(GridTransformerBlock, RunsOnSmallerGridsWithTheSameWeights) {
  tensor::Rng rng(2);
  nn::GridTransformerBlock block(8, 2, 16, 1, rng);
  autograd::NoGradGuard guard;
  EXPECT_EQ(block.forward(Variable(tensor::randn({1, 100, 8}, rng)), 10, 10).shape(), (tensor::Shape{1, 100, 8}));
  EXPECT_EQ(block.forward(Variable(tensor::randn({1, 49, 8}, rng)), 7, 7).shape(), (tensor::Shape{1, 49, 8}));
  EXPECT_THROW(block.forward(Variable(tensor::randn({1, 50, 8}, rng)), 7, 7), tensor::ShapeError);
}

}  // namespace
