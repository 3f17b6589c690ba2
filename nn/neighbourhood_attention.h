// Grid-neighbourhood multi-head self-attention and the pre-LN transformer block built on it: the
// layers of the GREViT critic. One token per cell of an X x Y grid (row-major); each token
// attends to the cells within `radius` of it (neighbourhood_attention_kernel.h). Grid size is a
// forward-time argument, so one trained model runs on grids of any size.
#pragma once

#include <memory>

#include "nn/layers.h"
#include "nn/neighbourhood_attention_kernel.h"

namespace grevit::nn {

// The neighbour table for (X, Y, radius, spacing, pitch), built once per process and shared.
std::shared_ptr<const kernels::GridNeighbourhood> grid_neighbourhood(int X, int Y, int radius, float spacing = 1.0f,
                                                                     int pitch = 1);

// Differentiable attention core on a fused projection: qkv is [B, N, 3 * heads * head_dim]
// laid out as [q | k | v], each heads-last. Returns [B, N, heads * head_dim]. Backward writes the
// gradient of the fused buffer directly (no split or merge copies).
autograd::Variable neighbourhood_attention(const autograd::Variable& qkv, const kernels::GridNeighbourhood& grid,
                                           int heads);

class NeighbourhoodAttention : public Module {
 public:
  NeighbourhoodAttention(int64_t features, int64_t heads, int radius, Rng& rng);
  // x: [B, X*Y, features] -> [B, X*Y, features]; spacing and pitch spread the stencil
  // (kernels::GridNeighbourhood).
  Variable forward(const Variable& x, int grid_x, int grid_y, float spacing = 1.0f, int pitch = 1) const;
  // residual + forward(x), the residual added by the output projection.
  Variable forward_residual(const Variable& x, int grid_x, int grid_y, const Variable& residual,
                            float spacing = 1.0f, int pitch = 1) const;
  int radius() const { return radius_; }

 private:
  int64_t features_, heads_;
  int radius_;
  std::shared_ptr<Linear> qkv_, out_;
};

// x + attn(LN(x)), then + MLP(LN(x)) with GELU: the pre-LN block of PyTorch's
// TransformerEncoderLayer(norm_first=True), with grid-neighbourhood attention.
// A batch [B, grid_x * grid_y, features] runs through autograd::batch_parallel in chunks of
// about kChunkTokens tokens (whole grids), so a pass has one parallel region, not one per op.
class GridTransformerBlock : public Module {
 public:
  // Measured on the block's forward+backward at 64 x 6 grids of 10 x 10 (bench_attention), 2
  // threads: 512 and 1,024 tokens within a few per cent quiet, 1,024 slightly better beside a
  // busy process; much smaller chunks lose to per-op overheads, larger ones to the last chunk.
  static constexpr int64_t kChunkTokens = 1024;
  // Fewer chunks than this and the batch runs unchunked (measured: six 32 x 32 grids ran 20%
  // slower in six chunks than op by op).
  static constexpr int64_t kMinChunks = 8;
  GridTransformerBlock(int64_t features, int64_t heads, int64_t mlp_hidden, int radius, Rng& rng);
  Variable forward(const Variable& x, int grid_x, int grid_y, float spacing = 1.0f, int pitch = 1) const;

 private:
  std::shared_ptr<LayerNorm> norm1_, norm2_;
  std::shared_ptr<NeighbourhoodAttention> attention_;
  std::shared_ptr<MLP> mlp_;
};

}  // namespace grevit::nn
