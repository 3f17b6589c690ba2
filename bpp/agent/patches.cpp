#include "bpp/agent/patches.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "tensor/parallel.h"

namespace grevit::bpp::agent {

float patch_scale(const Bin& bin, int reference_side, int height_scale) {
  if (reference_side <= 0) return 1.0f;
  const double floor_scale = static_cast<double>(std::max(bin.X, bin.Y)) / reference_side;
  const double height = height_scale > 0 ? static_cast<double>(bin.Z) / height_scale : 0.0;
  return static_cast<float>(std::max({1.0, floor_scale, height}));
}

namespace {

// Sample u of a patch at scale s and pitch p starts p floor(u s / p) cells from the token's cell.
std::vector<int> sample_starts(int patch_side, float s, int pitch) {
  std::vector<int> a(static_cast<size_t>(patch_side) + 1);
  const double coarse = static_cast<double>(s) / pitch;
  for (int u = 0; u <= patch_side; ++u)
    a[static_cast<size_t>(u)] = pitch * static_cast<int>(std::floor(static_cast<double>(u) * coarse));
  return a;
}

// Scaled state patches of one heightmap into out[X*Y * L*L] (patches.h).
void scaled_state_patches(const State& state, int patch_side, float s, int pitch, float height_unit, float* out) {
  const Bin& bin = state.bin;
  const int X = bin.X, Y = bin.Y, L = patch_side;
  const std::vector<int> a = sample_starts(L, s, pitch);
  // The sample squares have at most two widths (floor(s) and ceil(s) cells): the maxima of every
  // window of each width pair are tabulated once, row pass then column pass.
  std::vector<int> widths;
  for (int u = 0; u < L; ++u) {
    const int w = a[static_cast<size_t>(u) + 1] - a[static_cast<size_t>(u)];
    if (std::find(widths.begin(), widths.end(), w) == widths.end()) widths.push_back(w);
  }
  const size_t N = static_cast<size_t>(X) * Y, W = widths.size();
  std::vector<int> row_max(W * N), window_max(W * W * N);
  for (size_t wy = 0; wy < W; ++wy)
    for (int x = 0; x < X; ++x)
      for (int y = 0; y < Y; ++y) {
        int m = 0;
        for (int yy = y; yy < std::min(Y, y + widths[wy]); ++yy) m = std::max(m, state.height(x, yy));
        row_max[wy * N + static_cast<size_t>(x * Y + y)] = m;
      }
  for (size_t wx = 0; wx < W; ++wx)
    for (size_t wy = 0; wy < W; ++wy)
      for (int x = 0; x < X; ++x)
        for (int y = 0; y < Y; ++y) {
          int m = 0;
          for (int xx = x; xx < std::min(X, x + widths[wx]); ++xx)
            m = std::max(m, row_max[wy * N + static_cast<size_t>(xx * Y + y)]);
          window_max[(wx * W + wy) * N + static_cast<size_t>(x * Y + y)] = m;
        }
  std::vector<size_t> width_index(static_cast<size_t>(L));
  for (int u = 0; u < L; ++u) {
    const int w = a[static_cast<size_t>(u) + 1] - a[static_cast<size_t>(u)];
    width_index[static_cast<size_t>(u)] =
        static_cast<size_t>(std::find(widths.begin(), widths.end(), w) - widths.begin());
  }
  const float offset = height_unit - static_cast<float>(bin.Z);
  for (int i = 0; i < X; ++i)
    for (int j = 0; j < Y; ++j) {
      float* p = out + static_cast<size_t>(i * Y + j) * static_cast<size_t>(L * L);
      for (int u = 0; u < L; ++u)
        for (int v = 0; v < L; ++v) {
          const int x = i + a[static_cast<size_t>(u)], y = j + a[static_cast<size_t>(v)];
          p[u * L + v] = x < X && y < Y
                             ? (static_cast<float>(window_max[(width_index[static_cast<size_t>(u)] * W +
                                                               width_index[static_cast<size_t>(v)]) * N +
                                                              static_cast<size_t>(x * Y + y)]) + offset) / height_unit
                             : -1.0f;
        }
    }
}

void scaled_block_patch(const Block& block, int orientation, int patch_side, float s, int pitch, float height_unit,
                        float* out) {
  const Dims d = oriented(block, orientation);
  const int L = patch_side;
  const std::vector<int> a = sample_starts(L, s, pitch);
  auto cover = [&](int u, int extent) {
    const int lo = a[static_cast<size_t>(u)], hi = a[static_cast<size_t>(u) + 1];
    return static_cast<float>(std::clamp(extent - lo, 0, hi - lo)) / static_cast<float>(hi - lo);
  };
  const float h = static_cast<float>(d.h) / height_unit;
  for (int u = 0; u < L; ++u)
    for (int v = 0; v < L; ++v) out[u * L + v] = h * cover(u, d.w) * cover(v, d.l);
}

// The placement features (network.h) of every cell for one orientation's footprint w x l x h,
// from the heightmap's cells: a row pass (maximum, how many cells reach it, sum over l cells)
// then a column pass over w rows, O(X Y (w + l)).
void scaled_placement_features(const State& state, const Dims& d, int patch_side, float s, float height_unit,
                               float* out) {
  const Bin& bin = state.bin;
  const int X = bin.X, Y = bin.Y, w = d.w, l = d.l;
  const size_t N = static_cast<size_t>(X) * Y;
  std::fill(out, out + N * kPlacementFeatures, 0.0f);
  if (w > X || l > Y) return;
  const int cols = Y - l + 1;
  std::vector<int> rmax(static_cast<size_t>(X) * cols), rcount(rmax.size()), rsum(rmax.size());
  for (int x = 0; x < X; ++x)
    for (int y = 0; y < cols; ++y) {
      int m = -1, c = 0, sum = 0;
      for (int yy = y; yy < y + l; ++yy) {
        const int v = state.height(x, yy);
        sum += v;
        if (v > m) {
          m = v;
          c = 1;
        } else if (v == m) {
          ++c;
        }
      }
      const size_t k = static_cast<size_t>(x * cols + y);
      rmax[k] = m;
      rcount[k] = c;
      rsum[k] = sum;
    }
  const float cells = static_cast<float>(w) * static_cast<float>(l);
  const float sample_area = static_cast<float>(patch_side) * s * static_cast<float>(patch_side) * s;
  const float offset = height_unit - static_cast<float>(bin.Z), h = static_cast<float>(d.h) / height_unit;
  for (int i = 0; i + w <= X; ++i)
    for (int j = 0; j < cols; ++j) {
      int z = -1, supported = 0;
      int64_t sum = 0;
      for (int x = i; x < i + w; ++x) {
        const size_t k = static_cast<size_t>(x * cols + j);
        sum += rsum[k];
        if (rmax[k] > z) {
          z = rmax[k];
          supported = rcount[k];
        } else if (rmax[k] == z) {
          supported += rcount[k];
        }
      }
      int corners = 0;
      for (const auto& [x, y] : {std::pair{i, j}, std::pair{i, j + l - 1}, std::pair{i + w - 1, j},
                                 std::pair{i + w - 1, j + l - 1}})
        corners += state.height(x, y) == z ? 1 : 0;
      float* f = out + static_cast<size_t>(i * Y + j) * kPlacementFeatures;
      f[0] = (static_cast<float>(z) + offset) / height_unit;
      f[1] = f[0] + h;
      f[2] = (cells * static_cast<float>(z) - static_cast<float>(sum)) / height_unit / sample_area;
      f[3] = static_cast<float>(supported) / cells;
      f[4] = static_cast<float>(corners) / 4.0f;
      f[5] = f[1] <= 1.0f + 1e-6f ? 1.0f : 0.0f;
    }
}

}  // namespace

int lattice_pitch(const State& state, const Block& block, float s) {
  const Bin& bin = state.bin;
  for (int p = static_cast<int>(std::floor(static_cast<double>(s) + 1e-9)); p >= 2; --p) {
    if (bin.X % p != 0 || bin.Y % p != 0 || block.x % p != 0 || block.y % p != 0 || block.z % p != 0) continue;
    bool constant = true;
    for (int x = 0; x < bin.X && constant; ++x)
      for (int y = 0; y < bin.Y; ++y)
        if (state.height(x, y) != state.height(x - x % p, y - y % p)) {
          constant = false;
          break;
        }
    if (constant) return p;
  }
  return 1;
}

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
                            int patch_side, int height_scale, int reference_side, int pitch) {
  if (states.empty()) throw std::invalid_argument("make_patch_batch: no states");
  if (states.size() != blocks.size()) throw std::invalid_argument("make_patch_batch: one block per state needed");
  if (patch_side < 1) throw std::invalid_argument("make_patch_batch: patch side must be >= 1");
  if (reference_side < 0 || (reference_side > 0 && height_scale < 1))
    throw std::invalid_argument("make_patch_batch: scaled patches (reference side " + std::to_string(reference_side) +
                                ") need a height scale >= 1, not " + std::to_string(height_scale));
  if (height_scale < 0 || (reference_side == 0 && height_scale > 0 && states[0]->bin.Z > height_scale))
    throw std::invalid_argument("make_patch_batch: bin " + to_string(states[0]->bin) +
                                " is taller than the model's height scale " + std::to_string(height_scale) +
                                " (the training bin's height)");
  const auto bad_pitch = [&] {
    return std::invalid_argument("make_patch_batch: pitch " + std::to_string(pitch) +
                                 ": expected 1, or at most s with scaled patches");
  };
  if (pitch < 1 || (pitch > 1 && reference_side == 0)) throw bad_pitch();
  PatchBatch batch;
  batch.bin = states[0]->bin;
  batch.patch_side = patch_side;
  batch.height_scale = height_scale;
  batch.samples = static_cast<int>(states.size());
  const int P2 = patch_side * patch_side, N = batch.bin.cells();
  batch.state_patches.resize(static_cast<size_t>(batch.samples) * N * P2);
  batch.block_patches.resize(static_cast<size_t>(batch.samples) * kNumOrientations * P2);
  for (int b = 0; b < batch.samples; ++b)
    if (!(states[static_cast<size_t>(b)]->bin == batch.bin))
      throw std::invalid_argument("make_patch_batch: every state of a batch must have the same bin");
  if (reference_side > 0) {
    const Bin& bin = batch.bin;
    const float s = patch_scale(bin, reference_side, height_scale);
    if (static_cast<float>(pitch) > s) throw bad_pitch();
    const float height_unit = s * static_cast<float>(height_scale), extent = s * static_cast<float>(reference_side);
    batch.reference_side = reference_side;
    batch.scale = s;
    batch.pitch = pitch;
    batch.walls.resize(static_cast<size_t>(N) * kWallFeatures);
    for (int i = 0; i < bin.X; ++i)
      for (int j = 0; j < bin.Y; ++j) {
        float* wf = batch.walls.data() + static_cast<size_t>(i * bin.Y + j) * kWallFeatures;
        wf[0] = static_cast<float>(i) / extent;
        wf[1] = static_cast<float>(bin.X - i) / extent;
        wf[2] = static_cast<float>(j) / extent;
        wf[3] = static_cast<float>(bin.Y - j) / extent;
      }
    batch.placements.resize(static_cast<size_t>(batch.samples) * kNumOrientations * N * kPlacementFeatures);
    tensor::parallel_for(batch.samples * (kNumOrientations + 1), true, [&](int64_t task) {
      const int b = static_cast<int>(task / (kNumOrientations + 1)), o = static_cast<int>(task % (kNumOrientations + 1)) - 1;
      const State& st = *states[static_cast<size_t>(b)];
      if (o < 0) {
        scaled_state_patches(st, patch_side, s, pitch, height_unit, batch.state_patches.data() + static_cast<size_t>(b) * N * P2);
        return;
      }
      const Block& block = blocks[static_cast<size_t>(b)];
      scaled_block_patch(block, o, patch_side, s, pitch, height_unit,
                         batch.block_patches.data() + static_cast<size_t>((b * kNumOrientations + o) * P2));
      scaled_placement_features(st, oriented(block, o), patch_side, s, height_unit,
                                batch.placements.data() +
                                    static_cast<size_t>(b * kNumOrientations + o) * N * kPlacementFeatures);
    });
    return batch;
  }
  for (int b = 0; b < batch.samples; ++b) {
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
