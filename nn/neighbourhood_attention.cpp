#include "nn/neighbourhood_attention.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <mutex>
#include <stdexcept>
#include <tuple>

#include "autograd/batch_parallel.h"
#include "autograd/functions.h"

namespace grevit::nn {

namespace ag = grevit::autograd;

std::shared_ptr<const kernels::GridNeighbourhood> grid_neighbourhood(int X, int Y, int radius, float spacing, int pitch) {
  // A copy per thread in front of the shared table: every attention layer of every chunk of
  // batch_parallel asks for its tables, and one lock for all of them made the threads queue.
  static thread_local std::map<std::tuple<int, int, int, float, int>, std::shared_ptr<const kernels::GridNeighbourhood>> local;
  auto& mine = local[{X, Y, radius, spacing, pitch}];
  if (mine) return mine;
  static std::mutex mutex;
  static std::map<std::tuple<int, int, int, float, int>, std::shared_ptr<const kernels::GridNeighbourhood>> cache;
  std::lock_guard<std::mutex> lock(mutex);
  auto& entry = cache[{X, Y, radius, spacing, pitch}];
  if (!entry)
    entry = std::make_shared<const kernels::GridNeighbourhood>(kernels::make_grid_neighbourhood(X, Y, radius, spacing, pitch));
  mine = entry;
  return entry;
}

autograd::Variable neighbourhood_attention(const autograd::Variable& qkv, const kernels::GridNeighbourhood& grid,
                                           int heads) {
  if (!qkv.defined()) throw tensor::ShapeError("neighbourhood_attention: qkv is an undefined Variable");
  const Tensor& x = qkv.value();
  if (x.ndim() != 3 || x.dim(1) != grid.tokens() || heads < 1 || x.dim(2) % (3 * heads) != 0)
    throw tensor::ShapeError("neighbourhood_attention: qkv " + tensor::shape_string(x.shape()) + " must be [B, " +
                             std::to_string(grid.tokens()) + ", 3 * heads * head_dim] with heads = " +
                             std::to_string(heads));
  const int64_t B = x.dim(0), N = x.dim(1), d = x.dim(2) / 3;
  const kernels::AttentionShape shape{static_cast<int>(B), static_cast<int>(N), heads, static_cast<int>(d / heads)};
  const float scale = 1.0f / std::sqrt(static_cast<float>(shape.head_dim));
  Tensor out = Tensor::empty({B, N, d});
  Tensor lse = Tensor::empty({B, N, heads});
  kernels::neighbourhood_attention_forward(grid, shape, scale, x.data(), x.data() + d, x.data() + 2 * d, 3 * d,
                                           out.data(), d, lse.data());
  // The backward keeps the table alive through a shared handle.
  auto table = grid_neighbourhood(grid.X, grid.Y, grid.radius, grid.spacing, grid.pitch);
  return ag::make_result(
      out, {qkv},
      [x, out, lse, table, shape, scale, d](const Tensor& g) {
        Tensor dqkv = Tensor::empty(x.shape());
        kernels::neighbourhood_attention_backward(*table, shape, scale, x.data(), x.data() + d, x.data() + 2 * d,
                                                  3 * d, out.data(), g.data(), d, lse.data(), dqkv.data(),
                                                  dqkv.data() + d, dqkv.data() + 2 * d, 3 * d);
        return std::vector<Tensor>{dqkv};
      },
      "neighbourhood_attention", {x, out});
}

NeighbourhoodAttention::NeighbourhoodAttention(int64_t features, int64_t heads, int radius, Rng& rng)
    : features_(features), heads_(heads), radius_(radius) {
  if (heads < 1 || features % heads != 0)
    throw std::invalid_argument("NeighbourhoodAttention: " + std::to_string(features) +
                                " features do not split into " + std::to_string(heads) + " heads");
  if (radius < 0) throw std::invalid_argument("NeighbourhoodAttention: radius must be >= 0");
  qkv_ = register_module("qkv", std::make_shared<Linear>(features, 3 * features, rng));
  out_ = register_module("out", std::make_shared<Linear>(features, features, rng));
}

Variable NeighbourhoodAttention::forward(const Variable& x, int grid_x, int grid_y, float spacing, int pitch) const {
  return forward_residual(x, grid_x, grid_y, Variable(), spacing, pitch);
}

Variable NeighbourhoodAttention::forward_residual(const Variable& x, int grid_x, int grid_y, const Variable& residual,
                                                  float spacing, int pitch) const {
  if (x.value().ndim() != 3 || x.dim(2) != features_ || x.dim(1) != int64_t{grid_x} * grid_y)
    throw tensor::ShapeError("NeighbourhoodAttention: input " + tensor::shape_string(x.shape()) + " must be [B, " +
                             std::to_string(grid_x * grid_y) + ", " + std::to_string(features_) + "]");
  auto grid = grid_neighbourhood(grid_x, grid_y, radius_, spacing, pitch);
  const Variable core = neighbourhood_attention(qkv_->forward(x), *grid, static_cast<int>(heads_));
  return residual.defined() ? out_->forward_residual(core, residual) : out_->forward(core);
}

GridTransformerBlock::GridTransformerBlock(int64_t features, int64_t heads, int64_t mlp_hidden, int radius, Rng& rng) {
  norm1_ = register_module("norm1", std::make_shared<LayerNorm>(features));
  attention_ = register_module("attention", std::make_shared<NeighbourhoodAttention>(features, heads, radius, rng));
  norm2_ = register_module("norm2", std::make_shared<LayerNorm>(features));
  mlp_ = register_module("mlp", std::make_shared<MLP>(std::vector<int64_t>{features, mlp_hidden, features},
                                                      Activation::GELU, rng));
}

Variable GridTransformerBlock::forward(const Variable& x, int grid_x, int grid_y, float spacing, int pitch) const {
  auto block = [&](const Variable& in) {
    // The residual adds ride on the output projections (no pass of their own).
    Variable h = attention_->forward_residual(norm1_->forward(in), grid_x, grid_y, in, spacing, pitch);
    return mlp_->forward_residual(norm2_->forward(h), h);
  };
  const int64_t cells = std::max<int64_t>(int64_t{grid_x} * grid_y, 1);
  const int64_t grids_per_chunk = std::max<int64_t>(1, kChunkTokens / cells);
  // A few large grids (one state of a large bin) gain nothing from chunks: their ops share out
  // their own work, with less copying.
  if (x.value().ndim() != 3 || x.dim(0) < kMinChunks * grids_per_chunk) return block(x);
  return ag::batch_parallel(x, parameters(), grids_per_chunk, block);
}

}  // namespace grevit::nn
