#include "bpp/agent/network.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>

#include "autograd/batch_parallel.h"
#include "autograd/functions.h"
#include "tensor/parallel.h"
#include "tensor/ops.h"

namespace grevit::bpp::agent {

namespace ag = grevit::autograd;
using autograd::Variable;
using tensor::Tensor;

std::map<std::string, std::string> NetworkConfig::to_metadata(const std::string& prefix) const {
  std::map<std::string, std::string> m{{prefix + "features", std::to_string(features)},   {prefix + "heads", std::to_string(heads)},
          {prefix + "layers", std::to_string(layers)},       {prefix + "radius", std::to_string(radius)},
          {prefix + "mlp_hidden", std::to_string(mlp_hidden)}, {prefix + "patch_side", std::to_string(patch_side)},
          {prefix + "max_side", std::to_string(max_side)},   {prefix + "sigmoid_output", sigmoid_output ? "1" : "0"},
          {prefix + "placement_features", placement_features ? "1" : "0"},
          {prefix + "height_scale", std::to_string(height_scale)}};
  // Written only when set: the metadata of every other model stays what it was.
  if (reference_side > 0) m[prefix + "reference_side"] = std::to_string(reference_side);
  if (flush_placements) m[prefix + "flush_placements"] = "1";
  if (lattice_reading) m[prefix + "lattice_reading"] = "1";
  if (symmetries != 1) m[prefix + "symmetries"] = std::to_string(symmetries);
  return m;
}

std::string NetworkConfig::cannot_read(const Bin& bin) const {
  if (reference_side > 0) return "";
  if (bin.X > max_side || bin.Y > max_side)
    return "bin " + to_string(bin) + " is larger than the training bin of the model (" + std::to_string(max_side) +
           " cells per side, where its positional tables stop; a model trained with --reference-side reads any bin)";
  if (height_scale > 0 && bin.Z > height_scale)
    return "bin " + to_string(bin) + " is taller than the model's height scale " + std::to_string(height_scale) +
           " (the training bin's height)";
  return "";
}

static_assert(kLimits.side == kMaxBinSide, "model sides are bounded by the bin side");

NetworkConfig NetworkConfig::from_metadata(const std::map<std::string, std::string>& m, const std::string& prefix,
                                           const std::string& origin) {
  // Every field is bounded, so that a small file cannot ask for a huge network (the bounds are
  // those of `grevit train`'s flags, kLimits).
  auto get = [&](const std::string& key, int lo, int hi) {
    auto it = m.find(prefix + key);
    if (it == m.end()) throw std::runtime_error(origin + ": metadata lacks '" + prefix + key + "'");
    const std::string& text = it->second;
    const bool digits = !text.empty() && text.size() <= 9 && text.find_first_not_of("0123456789") == std::string::npos;
    const int v = digits ? std::stoi(text) : -1;
    if (!digits || v < lo || v > hi)
      throw std::runtime_error(origin + ": metadata '" + prefix + key + "' = '" + text + "': expected an integer in " +
                               std::to_string(lo) + ".." + std::to_string(hi));
    return v;
  };
  const NetworkLimits& b = kLimits;
  NetworkConfig c;
  c.features = get("features", 1, b.features);
  c.heads = get("heads", 1, b.heads);
  c.layers = get("layers", 0, b.layers);
  c.radius = get("radius", 0, b.radius);
  c.mlp_hidden = get("mlp_hidden", 1, b.mlp_hidden);
  c.patch_side = get("patch_side", 1, b.side);
  c.max_side = get("max_side", 1, b.side);
  c.sigmoid_output = get("sigmoid_output", 0, 1) != 0;
  // Absent in models written before the option existed: those have none.
  c.placement_features = m.count(prefix + "placement_features") ? get("placement_features", 0, 1) != 0 : false;
  c.height_scale = m.count(prefix + "height_scale") ? get("height_scale", 0, b.side) : 0;
  c.reference_side = m.count(prefix + "reference_side") ? get("reference_side", 1, b.side) : 0;
  c.flush_placements = m.count(prefix + "flush_placements") ? get("flush_placements", 0, 1) != 0 : false;
  c.lattice_reading = m.count(prefix + "lattice_reading") ? get("lattice_reading", 0, 1) != 0 : false;
  c.symmetries = m.count(prefix + "symmetries") ? get("symmetries", 1, 8) : 1;
  if (c.reference_side > 0 && (c.height_scale < 1 || !c.placement_features))
    throw std::runtime_error(origin + ": metadata '" + prefix + "reference_side' = " + std::to_string(c.reference_side) +
                             " needs '" + prefix + "height_scale' >= 1 and '" + prefix + "placement_features' = 1");
  if (c.features % c.heads != 0)
    throw std::runtime_error(origin + ": metadata '" + prefix + "features' = " + std::to_string(c.features) +
                             " is not a multiple of '" + prefix + "heads' = " + std::to_string(c.heads));
  return c;
}

int64_t NetworkConfig::parameter_count() const {
  const int64_t d = features, P2 = int64_t{patch_side} * patch_side, h = mlp_hidden;
  const int64_t per_block = 2 * (2 * d)                   // norm1, norm2
                            + (d * 3 * d + 3 * d)         // attention qkv
                            + (d * d + d)                 // attention out
                            + (d * h + h) + (h * d + d);  // MLP
  const int64_t positions = reference_side > 0 ? int64_t{kWallFeatures} * d : 2 * int64_t{max_side} * d;
  return (P2 * d + d) + P2 * d + positions + layers * per_block + 2 * d + (d + 1) +
         (placement_features ? int64_t{kPlacementFeatures} * d : 0);
}

GREViTNetwork::GREViTNetwork(const NetworkConfig& config, tensor::Rng& rng) : config_(config) {
  if (config.features < 1 || config.heads < 1 || config.features % config.heads != 0 || config.layers < 0 ||
      config.radius < 0 || config.mlp_hidden < 1 || config.patch_side < 1 || config.max_side < 1 ||
      config.height_scale < 0 || config.reference_side < 0 ||
      (config.reference_side > 0 && (config.height_scale < 1 || !config.placement_features)))
    throw std::invalid_argument("GREViTNetwork: invalid configuration (features " + std::to_string(config.features) +
                                ", heads " + std::to_string(config.heads) + ")");
  const int64_t P2 = int64_t{config.patch_side} * config.patch_side, d = config.features;
  state_embed_ = register_module("state_embed", std::make_shared<nn::Linear>(P2, d, rng));
  block_embed_ = register_module("block_embed", std::make_shared<nn::Linear>(P2, d, rng, false));
  if (config.reference_side > 0) {
    wall_embed_ = register_module("wall_embed", std::make_shared<nn::Linear>(kWallFeatures, d, rng, false));
  } else {
    pos_x_ = register_parameter("pos_x", tensor::randn({config.max_side, d}, rng, 0.02f));
    pos_y_ = register_parameter("pos_y", tensor::randn({config.max_side, d}, rng, 0.02f));
  }
  for (int i = 0; i < config.layers; ++i)
    blocks_.push_back(register_module("block" + std::to_string(i),
                                      std::make_shared<nn::GridTransformerBlock>(d, config.heads, config.mlp_hidden,
                                                                                 config.radius, rng)));
  final_norm_ = register_module("final_norm", std::make_shared<nn::LayerNorm>(d));
  head_ = register_module("head", std::make_shared<nn::Linear>(d, 1, rng));
  // A zero head: every output starts at 0 (Q = 0, uniform actor) instead of a random value per
  // token of about the size of the packing ratios the critic must learn to tell apart.
  for (Variable p : head_->parameters()) std::fill_n(p.value().data(), p.value().numel(), 0.0f);
  if (config.placement_features)
    feature_embed_ = register_module("feature_embed", std::make_shared<nn::Linear>(kPlacementFeatures, d, rng, false));
}

Tensor placement_features(const PatchBatch& batch) {
  const int64_t N = batch.bin.cells(), P = static_cast<int64_t>(batch.pairs.size());
  if (batch.reference_side > 0) {  // computed on the cells by make_patch_batch: gathered per pair
    Tensor out = Tensor::empty({P * N, kPlacementFeatures});
    for (int64_t p = 0; p < P; ++p) {
      const auto& pr = batch.pairs[static_cast<size_t>(p)];
      const float* src =
          batch.placements.data() + (int64_t{pr.sample} * kNumOrientations + pr.orientation) * N * kPlacementFeatures;
      std::copy(src, src + N * kPlacementFeatures, out.data() + p * N * kPlacementFeatures);
    }
    return out;
  }
  const int L = batch.patch_side;
  const int64_t P2 = int64_t{L} * L;
  Tensor out = Tensor::empty({P * N, kPlacementFeatures});
  tensor::parallel_for(P, true, [&](int64_t p) {
    const auto& pr = batch.pairs[static_cast<size_t>(p)];
    const float* block = batch.block_patches.data() + (int64_t{pr.sample} * kNumOrientations + pr.orientation) * P2;
    // The footprint's extents in the patch (w along x = patch rows, l along y).
    int w = 0, l = 0;
    float height = 0.0f;
    for (int i = 0; i < L; ++i)
      for (int j = 0; j < L; ++j)
        if (block[i * L + j] > 0.0f) {
          w = std::max(w, i + 1);
          l = std::max(l, j + 1);
          height = block[i * L + j];
        }
    const int cells = w * l;
    for (int64_t n = 0; n < N; ++n) {
      const float* st = batch.state_patches.data() + (int64_t{pr.sample} * N + n) * P2;
      float z = -1.0f, sum = 0.0f;
      bool inside = cells > 0;
      for (int i = 0; i < w; ++i)
        for (int j = 0; j < l; ++j) {
          const float v = st[i * L + j];
          inside = inside && v >= 0.0f;
          z = std::max(z, v);
          sum += v;
        }
      int supported = 0;
      for (int i = 0; i < w; ++i)
        for (int j = 0; j < l; ++j) supported += st[i * L + j] == z ? 1 : 0;
      int corners = 0;
      if (cells > 0)
        for (const int c : {0, (w - 1) * L, l - 1, (w - 1) * L + l - 1}) corners += st[c] == z ? 1 : 0;
      float* f = out.data() + (p * N + n) * kPlacementFeatures;
      if (!inside) {  // the footprint leaves the bin: an infeasible placement, neutral features
        std::fill(f, f + kPlacementFeatures, 0.0f);
        continue;
      }
      f[0] = z;
      f[1] = z + height;
      f[2] = (static_cast<float>(cells) * z - sum) / static_cast<float>(P2);
      f[3] = static_cast<float>(supported) / static_cast<float>(cells);
      f[4] = static_cast<float>(corners) / 4.0f;
      f[5] = z + height <= 1.0f + 1e-6f ? 1.0f : 0.0f;
    }
  });
  return out;
}

namespace {

// The gradients shared by both token assemblies: of the state embedding (ds), of the block
// embedding (db) and of each cell's position row (the sum over pairs, total). Every sum runs over
// the pairs in pair order and the cells in cell order, whatever the thread count; each loop writes
// contiguous feature rows (a loop over features outermost walked the gradient with a stride of d).
struct TokenGradients {
  Tensor ds, db, total;
};

TokenGradients token_gradients(const Tensor& g, const std::vector<OrientationPair>& pairs,
                               const tensor::Shape& s_shape, const tensor::Shape& b_shape, int64_t N, int64_t d) {
  const int64_t P = static_cast<int64_t>(pairs.size());
  TokenGradients out{Tensor::zeros(s_shape), Tensor::zeros(b_shape), Tensor::zeros({N, d})};
  Tensor per_pair = Tensor::zeros({P, d});
  const float* pg = g.data();
  // ds[sample, n] and total[n]: parallel over cells.
  tensor::parallel_for(N, true, [&](int64_t n) {
    float* t = out.total.data() + n * d;
    for (int64_t p = 0; p < P; ++p) {
      const float* row = pg + (p * N + n) * d;
      float* srow = out.ds.data() + (int64_t{pairs[static_cast<size_t>(p)].sample} * N + n) * d;
      for (int64_t k = 0; k < d; ++k) {
        srow[k] += row[k];
        t[k] += row[k];
      }
    }
  });
  // The block embedding of a pair gets the sum over its cells: parallel over pairs, then added
  // into its (sample, orientation) row in pair order.
  tensor::parallel_for(P, true, [&](int64_t p) {
    float* acc = per_pair.data() + p * d;
    for (int64_t n = 0; n < N; ++n) {
      const float* row = pg + (p * N + n) * d;
      for (int64_t k = 0; k < d; ++k) acc[k] += row[k];
    }
  });
  for (int64_t p = 0; p < P; ++p) {
    const auto& pr = pairs[static_cast<size_t>(p)];
    float* brow = out.db.data() + (int64_t{pr.sample} * kNumOrientations + pr.orientation) * d;
    for (int64_t k = 0; k < d; ++k) brow[k] += per_pair.data()[p * d + k];
  }
  return out;
}

// token[p, n] = state[s_p, n] + block[s_p * 6 + o_p] + pos_x[n / Y] + pos_y[n % Y]: the embedding
// of a [state patch | block patch] token plus its position, for every evaluated pair, in one pass.
Variable assemble_tokens(const Variable& state_emb, const Variable& block_emb, const Variable& pos_x,
                         const Variable& pos_y, const std::vector<OrientationPair>& pairs, int X, int Y) {
  const int64_t N = int64_t{X} * Y, d = state_emb.dim(-1), P = static_cast<int64_t>(pairs.size());
  Tensor out = Tensor::empty({P, N, d});
  const float* es = state_emb.value().data();
  const float* eb = block_emb.value().data();
  const float* px = pos_x.value().data();
  const float* py = pos_y.value().data();
  float* o = out.data();
  tensor::parallel_for(P, true, [&](int64_t p) {
    const auto& pr = pairs[static_cast<size_t>(p)];
    const float* bvec = eb + (int64_t{pr.sample} * kNumOrientations + pr.orientation) * d;
    for (int64_t n = 0; n < N; ++n) {
      const float* s = es + (int64_t{pr.sample} * N + n) * d;
      const float* a = px + (n / Y) * d;
      const float* c = py + (n % Y) * d;
      float* t = o + (p * N + n) * d;
      for (int64_t k = 0; k < d; ++k) t[k] = s[k] + bvec[k] + a[k] + c[k];
    }
  });
  const tensor::Shape s_shape = state_emb.shape(), b_shape = block_emb.shape(), x_shape = pos_x.shape(),
                      y_shape = pos_y.shape();
  return ag::make_result(
      out, {state_emb, block_emb, pos_x, pos_y},
      [pairs, s_shape, b_shape, x_shape, y_shape, N, d, Y](const Tensor& g) {
        TokenGradients t = token_gradients(g, pairs, s_shape, b_shape, N, d);
        // total[n] is the gradient of both positional rows of cell n.
        Tensor dx = Tensor::zeros(x_shape), dy = Tensor::zeros(y_shape);
        for (int64_t n = 0; n < N; ++n)
          for (int64_t k = 0; k < d; ++k) {
            dx.data()[(n / Y) * d + k] += t.total.data()[n * d + k];
            dy.data()[(n % Y) * d + k] += t.total.data()[n * d + k];
          }
        return std::vector<Tensor>{t.ds, t.db, dx, dy};
      },
      "assemble_tokens");
}

// token[p, n] = state[s_p, n] + block[s_p * 6 + o_p] + position[n]: the scaled network's tokens,
// whose position rows are the wall embedding of each cell.
Variable assemble_tokens_at(const Variable& state_emb, const Variable& block_emb, const Variable& position,
                            const std::vector<OrientationPair>& pairs) {
  const int64_t N = position.dim(0), d = state_emb.dim(-1), P = static_cast<int64_t>(pairs.size());
  Tensor out = Tensor::empty({P, N, d});
  const float* es = state_emb.value().data();
  const float* eb = block_emb.value().data();
  const float* pos = position.value().data();
  float* o = out.data();
  tensor::parallel_for(P, true, [&](int64_t p) {
    const auto& pr = pairs[static_cast<size_t>(p)];
    const float* bvec = eb + (int64_t{pr.sample} * kNumOrientations + pr.orientation) * d;
    for (int64_t n = 0; n < N; ++n) {
      const float* s = es + (int64_t{pr.sample} * N + n) * d;
      const float* c = pos + n * d;
      float* t = o + (p * N + n) * d;
      for (int64_t k = 0; k < d; ++k) t[k] = s[k] + bvec[k] + c[k];
    }
  });
  const tensor::Shape s_shape = state_emb.shape(), b_shape = block_emb.shape();
  return ag::make_result(
      out, {state_emb, block_emb, position},
      [pairs, s_shape, b_shape, N, d](const Tensor& g) {
        TokenGradients t = token_gradients(g, pairs, s_shape, b_shape, N, d);
        return std::vector<Tensor>{t.ds, t.db, t.total};
      },
      "assemble_tokens_at");
}

}  // namespace

PatchBatch make_patch_batch(const NetworkConfig& net, const std::vector<const State*>& states,
                            const std::vector<Block>& blocks, int pitch) {
  return make_patch_batch(states, blocks, net.patch_side, net.height_scale, net.reference_side, pitch);
}

namespace {

// The pairs [p0, p1) of a batch as a batch of their own: the samples they read (in order of first
// use) with their patches, and the pairs renumbered to them.
PatchBatch pairs_subset(const PatchBatch& batch, int64_t p0, int64_t p1) {
  PatchBatch sub;
  sub.bin = batch.bin;
  sub.patch_side = batch.patch_side;
  sub.height_scale = batch.height_scale;
  sub.reference_side = batch.reference_side;
  sub.scale = batch.scale;
  sub.pitch = batch.pitch;
  sub.walls = batch.walls;
  const int64_t N = batch.bin.cells(), P2 = int64_t{batch.patch_side} * batch.patch_side;
  const int64_t state_size = N * P2, block_size = kNumOrientations * P2;
  const int64_t placement_size = batch.placements.empty() ? 0 : kNumOrientations * N * kPlacementFeatures;
  std::vector<int> local(static_cast<size_t>(batch.samples), -1);
  for (int64_t p = p0; p < p1; ++p) {
    const OrientationPair& pr = batch.pairs[static_cast<size_t>(p)];
    int& at = local[static_cast<size_t>(pr.sample)];
    if (at < 0) {
      at = sub.samples++;
      const auto copy = [&](const std::vector<float>& from, std::vector<float>& to, int64_t size) {
        to.insert(to.end(), from.begin() + pr.sample * size, from.begin() + (pr.sample + 1) * size);
      };
      copy(batch.state_patches, sub.state_patches, state_size);
      copy(batch.block_patches, sub.block_patches, block_size);
      if (placement_size > 0) copy(batch.placements, sub.placements, placement_size);
    }
    sub.pairs.push_back({at, pr.orientation});
  }
  return sub;
}

}  // namespace

Variable GREViTNetwork::forward(const PatchBatch& batch) const {
  const Bin& bin = batch.bin;
  if (batch.reference_side != config_.reference_side)
    throw std::invalid_argument("GREViT network: patches made with reference side " +
                                std::to_string(batch.reference_side) + ", the model reads bins with " +
                                std::to_string(config_.reference_side));
  if (config_.reference_side == 0 && (bin.X > config_.max_side || bin.Y > config_.max_side))
    throw std::invalid_argument("GREViT network: bin " + to_string(bin) + " is larger than the model's " +
                                std::to_string(config_.max_side) + " cells per side");
  if (batch.patch_side != config_.patch_side)
    throw std::invalid_argument("GREViT network: patch side " + std::to_string(batch.patch_side) +
                                " differs from the model's " + std::to_string(config_.patch_side));
  if (batch.height_scale != config_.height_scale)
    throw std::invalid_argument("GREViT network: patches made with height scale " + std::to_string(batch.height_scale) +
                                ", the model reads heights with " + std::to_string(config_.height_scale));
  if (batch.pairs.empty()) throw std::invalid_argument("GREViT network: no (sample, orientation) pairs to evaluate");
  const int64_t P = static_cast<int64_t>(batch.pairs.size()), N = std::max<int64_t>(bin.cells(), 1);
  // Every (sample, orientation) pair runs through the network on its own, so the pass is one
  // batch_parallel region over chunks of pairs (one barrier, not one per op). A chunk holds whole
  // samples (their pairs share the state's embedding), at most kChunkTokens tokens where a
  // sample allows, and a batch has at least eight chunks where it has samples enough, so that a
  // small batch still spreads over the threads (no thread count enters). A single sample (a
  // greedy decision) is one chunk: its ops then share out their own work as before.
  const int64_t per_chunk = std::clamp<int64_t>((P + 7) / 8, 1, std::max<int64_t>(1, nn::GridTransformerBlock::kChunkTokens / N));
  std::vector<int64_t> starts{0};
  for (int64_t p = 1; p < P; ++p)
    if (batch.pairs[static_cast<size_t>(p)].sample != batch.pairs[static_cast<size_t>(p) - 1].sample &&
        p - starts.back() >= per_chunk)
      starts.push_back(p);
  starts.push_back(P);
  return ag::batch_parallel(starts, parameters(), [&](int64_t p0, int64_t p1) {
    return p0 == 0 && p1 == P ? forward_pairs(batch) : forward_pairs(pairs_subset(batch, p0, p1));
  });
}

Variable GREViTNetwork::forward_pairs(const PatchBatch& batch) const {
  const Bin& bin = batch.bin;
  const int64_t S = batch.samples, N = bin.cells(), P2 = int64_t{batch.patch_side} * batch.patch_side;
  const Variable state_in(Tensor::from_vector({S, N, P2}, batch.state_patches));
  const Variable block_in(Tensor::from_vector({S * kNumOrientations, P2}, batch.block_patches));
  Variable h = config_.reference_side > 0
                   ? assemble_tokens_at(state_embed_->forward(state_in), block_embed_->forward(block_in),
                                        wall_embed_->forward(Variable(Tensor::from_vector({N, kWallFeatures}, batch.walls))),
                                        batch.pairs)
                   : assemble_tokens(state_embed_->forward(state_in), block_embed_->forward(block_in), pos_x_, pos_y_,
                                     batch.pairs, bin.X, bin.Y);
  if (config_.placement_features) {
    const int64_t P = static_cast<int64_t>(batch.pairs.size());
    h = h + ag::reshape(feature_embed_->forward(Variable(placement_features(batch))), {P, N, config_.features});
  }
  for (const auto& block : blocks_) h = block->forward(h, bin.X, bin.Y, batch.scale, batch.pitch);
  Variable q = ag::reshape(head_->forward(final_norm_->forward(h)), {static_cast<int64_t>(batch.pairs.size()), N});
  return config_.sigmoid_output ? ag::sigmoid(q) : q;
}

Variable pairs_to_actions(const Variable& outputs, const std::vector<OrientationPair>& pairs, int samples,
                          float fill) {
  const int64_t P = outputs.dim(0), N = outputs.dim(1);
  if (P != static_cast<int64_t>(pairs.size()))
    throw std::invalid_argument("pairs_to_actions: " + std::to_string(P) + " rows for " +
                                std::to_string(pairs.size()) + " pairs");
  Tensor out = Tensor::full({samples, kNumOrientations * N}, fill);
  for (int64_t p = 0; p < P; ++p) {
    const auto& pr = pairs[static_cast<size_t>(p)];
    std::memcpy(out.data() + (int64_t{pr.sample} * kNumOrientations + pr.orientation) * N, outputs.value().data() + p * N,
                static_cast<size_t>(N) * sizeof(float));
  }
  return ag::make_result(
      out, {outputs},
      [pairs, P, N](const Tensor& g) {
        Tensor d = Tensor::empty({P, N});
        for (int64_t p = 0; p < P; ++p) {
          const auto& pr = pairs[static_cast<size_t>(p)];
          std::memcpy(d.data() + p * N, g.data() + (int64_t{pr.sample} * kNumOrientations + pr.orientation) * N,
                      static_cast<size_t>(N) * sizeof(float));
        }
        return std::vector<Tensor>{d};
      },
      "pairs_to_actions");
}

}  // namespace grevit::bpp::agent
