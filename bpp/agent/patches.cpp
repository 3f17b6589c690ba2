#include "bpp/agent/patches.h"

#include <algorithm>
#include <stdexcept>

namespace grevit::bpp::agent {

void state_patches(const State& state, int patch_side, int height_scale, float* out) {
  const Bin& bin = state.bin;
  const int P = patch_side;
  const float inv_z = 1.0f / static_cast<float>(height_scale > 0 ? height_scale : bin.Z);
  const int offset = height_scale > 0 ? height_scale - bin.Z : 0;
  for (int i = 0; i < bin.X; ++i)
    for (int j = 0; j < bin.Y; ++j) {
      float* p = out + static_cast<size_t>((i * bin.Y + j) * P * P);
      for (int u = 0; u < P; ++u)
        for (int v = 0; v < P; ++v) {
          const int x = i + u, y = j + v;
          p[u * P + v] = (x < bin.X && y < bin.Y) ? static_cast<float>(state.height(x, y) + offset) * inv_z : -1.0f;
        }
    }
}

void block_patch(const Block& block, int orientation, int Z, int patch_side, int height_scale, float* out) {
  const Dims d = oriented(block, orientation);
  const int P = patch_side;
  std::fill_n(out, P * P, 0.0f);
  const float h = static_cast<float>(d.h) / static_cast<float>(height_scale > 0 ? height_scale : Z);
  for (int u = 0; u < std::min(d.w, P); ++u)
    for (int v = 0; v < std::min(d.l, P); ++v) out[u * P + v] = h;
}

PatchBatch make_patch_batch(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                            int patch_side, int height_scale) {
  if (states.empty()) throw std::invalid_argument("make_patch_batch: no states");
  if (states.size() != blocks.size()) throw std::invalid_argument("make_patch_batch: one block per state needed");
  if (patch_side < 1) throw std::invalid_argument("make_patch_batch: patch side must be >= 1");
  if (height_scale < 0 || (height_scale > 0 && states[0]->bin.Z > height_scale))
    throw std::invalid_argument("make_patch_batch: bin " + to_string(states[0]->bin) +
                                " is taller than the model's height scale " + std::to_string(height_scale) +
                                " (the training bin's height)");
  PatchBatch batch;
  batch.bin = states[0]->bin;
  batch.patch_side = patch_side;
  batch.height_scale = height_scale;
  batch.samples = static_cast<int>(states.size());
  const int P2 = patch_side * patch_side, N = batch.bin.cells();
  batch.state_patches.resize(static_cast<size_t>(batch.samples) * N * P2);
  batch.block_patches.resize(static_cast<size_t>(batch.samples) * kNumOrientations * P2);
  for (int b = 0; b < batch.samples; ++b) {
    if (!(states[static_cast<size_t>(b)]->bin == batch.bin))
      throw std::invalid_argument("make_patch_batch: every state of a batch must have the same bin");
    state_patches(*states[static_cast<size_t>(b)], patch_side, height_scale, batch.state_patches.data() + static_cast<size_t>(b) * N * P2);
    for (int o = 0; o < kNumOrientations; ++o)
      block_patch(blocks[static_cast<size_t>(b)], o, batch.bin.Z, patch_side, height_scale,
                  batch.block_patches.data() + static_cast<size_t>((b * kNumOrientations + o) * P2));
  }
  return batch;
}

void add_feasible_orientations(PatchBatch& batch, const std::vector<const uint8_t*>& masks) {
  const int N = batch.bin.cells();
  for (int b = 0; b < batch.samples; ++b)
    for (int o = 0; o < kNumOrientations; ++o) {
      const uint8_t* m = masks[static_cast<size_t>(b)] + o * N;
      if (std::any_of(m, m + N, [](uint8_t v) { return v != 0; })) batch.pairs.push_back({b, o});
    }
}

}  // namespace grevit::bpp::agent
