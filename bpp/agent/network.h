// The GREViT network (paper section IV, Fig. 2): patch embedding, positional information, L
// layers of gradual receptive expansion (grid-neighbourhood attention), and a per-token head.
// One output per (orientation, cell) = per action. The critic reads it as Q(s, b, a); the actor
// as logits. The same class serves both, with its own settings.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "bpp/agent/patches.h"
#include "nn/neighbourhood_attention.h"

namespace grevit::bpp::agent {

struct NetworkConfig {
  int features = 64;
  int heads = 4;
  // GRE: each layer lets a token see the (2r+1)^2 grid neighbourhood at radius r, so after L
  // layers token (i, j) sees the cells [i - rL, i + L_p - 1 + rL] (its own patch reaches L_p - 1
  // cells towards +x, +y). Radius 3 x 3 layers covers a 10 x 10 bin from every token (rL >= 9),
  // the cheapest such network here (bench_agent BM_Critic*: cheaper than radius 1 x 9 layers or
  // radius 2 x 5 layers); an earlier shipped bin-10 model had radius 1 x 3 layers.
  int layers = 3;
  int radius = 3;
  int mlp_hidden = 128;
  int patch_side = 5;   // L_p of the training bin
  int max_side = 10;    // largest bin side the positional tables cover (the training bin's)
  bool sigmoid_output = true;  // squash outputs to (0, 1): Q is a packing ratio (paper IV-B)
  // Add to every token's embedding a linear embedding of its placement's geometry, computed from
  // the token's own two patches (placement_features): resting height, top, void volume, support,
  // corners, fit. The paper's network must learn these max / equality tests over a footprint
  // from the raw patches; given them it fits placement values far faster. Off in the paper's
  // network (and in models written before the option existed).
  bool placement_features = false;
  // Heights are read as (H + S - Z) / S with S = height_scale, the training bin's Z: the lid sits
  // at 1 on every bin, and a unit of height is the same on every bin. A bin of height Z < S then
  // reads as a bin of height S whose floor is raised by S - Z, which is the same free space above
  // (the stability rule only compares heights), so a model trained on one bin sees a smaller
  // one as a state it knows. 0: heights divided by each bin's own Z (models written before this
  // option; they read differently on smaller bins).
  int height_scale = 10;
  // The any-bin network (0: off, the paper's network and every model written before it). With
  // R > 0 the network reads a bin in units of s = max(1, max(X, Y) / R, Z / height_scale) cells
  // (patches.h, scaled patches): its patches sample squares of s x s cells, its attention stencil
  // is spread s cells apart (nn::kernels::GridNeighbourhood), its placement features are computed
  // on the cells, and in place of the positional tables (which stop at max_side) each token gets a
  // linear embedding of its distances to the four walls in units of s R. So a bin R s cells a side
  // with items scaled to it reads as the R-cell bin, whatever s, and no table limits the bin.
  // Placement features are always on in this mode (the coarse samples alone cannot place exactly).
  int reference_side = 0;
  // How the model is played, not what it computes: its decisions (the greedy policy's, and the
  // planners' candidates at the decision) choose only among the flush placements
  // (bpp::keep_flush_actions: the block against a wall or a taller column along x and along y).
  // On a floor much finer than the blocks, the greedy argmax otherwise lands on placements
  // between others whose gaps no later block can fill. Off (all feasible actions) unless set.
  bool flush_placements = false;
  // How the model is played, too (the any-bin network only): a state whose heightmap, bin floor
  // and block all lie on a lattice of p cells (patches.h, lattice_pitch) is read at that pitch,
  // exactly as the bin p times smaller with every box p times smaller, when that bin is no
  // smaller than the reference side. Training reads at pitch 1. Off unless set.
  bool lattice_reading = false;
  // How the model is played, too: the greedy policy's Q is the mean of the network's over this
  // many symmetries of the bin floor (agent.h, averaged_symmetries; 8 on a square floor), each a
  // network pass of the state turned. Still one greedy choice among the current block's
  // placements, with no lookahead: an average of the one critic seen eight ways. 1 unless set.
  int symmetries = 1;

  std::map<std::string, std::string> to_metadata(const std::string& prefix) const;
  // Whether the network can read `bin`; when not, why (an empty string when it can).
  std::string cannot_read(const Bin& bin) const;
  // Throws std::runtime_error naming `origin` and the key when a field is missing, malformed or
  // outside kLimits.
  static NetworkConfig from_metadata(const std::map<std::string, std::string>& m, const std::string& prefix,
                                     const std::string& origin);
  // The number of floats in the network's parameters (GREViTNetwork::parameters()), computed
  // without building it: a model file's tensors are checked against it first.
  int64_t parameter_count() const;
  bool operator==(const NetworkConfig&) const = default;
};

// The largest settings a model file (and `grevit train`) may ask for.
struct NetworkLimits {
  int features = 4096, heads = 64, layers = 64, radius = 32, mlp_hidden = 16384;
  int side = 100;  // patch_side, max_side, height_scale: at most a bin side (bpp::kMaxBinSide)
};
inline constexpr NetworkLimits kLimits{};

class GREViTNetwork : public nn::Module {
 public:
  GREViTNetwork(const NetworkConfig& config, tensor::Rng& rng);
  const NetworkConfig& config() const { return config_; }

  // Outputs [pairs, X*Y]: row p is orientation pairs[p].orientation of sample pairs[p].sample.
  // Throws std::invalid_argument when the batch's bin is larger than max_side or its patch side
  // differs from the model's.
  // The pairs run through autograd::batch_parallel in chunks of at most
  // nn::GridTransformerBlock::kChunkTokens tokens.
  autograd::Variable forward(const PatchBatch& batch) const;

 private:
  // forward() on one chunk of pairs (the whole batch, or pairs_subset of it).
  autograd::Variable forward_pairs(const PatchBatch& batch) const;
  NetworkConfig config_;
  std::shared_ptr<nn::Linear> state_embed_, block_embed_, head_;
  autograd::Variable pos_x_, pos_y_;
  std::vector<std::shared_ptr<nn::GridTransformerBlock>> blocks_;
  std::shared_ptr<nn::LayerNorm> final_norm_;
  std::shared_ptr<nn::Linear> feature_embed_;  // with placement_features
  std::shared_ptr<nn::Linear> wall_embed_;     // with reference_side
};

// The patches `net` reads for these states (its patch side, height scale and reference side), at
// `pitch` (patches.h).
PatchBatch make_patch_batch(const NetworkConfig& net, const std::vector<const State*>& states,
                            const std::vector<Block>& blocks, int pitch = 1);

// The placement of the token's orientation at its cell, read from its patches (heights in units
// of Z; the footprint = the block patch's non-zero cells; z = the footprint's highest cell):
//   0: z   1: z + h   2: void volume under the block, sum (z - H) / L_p^2
//   3: supported share of the footprint (cells at z)   4: corners at z / 4
//   5: 1 if the footprint is inside the bin and z + h <= 1, else 0
// [pairs * X*Y, kPlacementFeatures]. Finite for every token, feasible or not. For scaled
// patches, the same read from the cells (batch.placements): heights in units of s *
// height_scale, the void volume over (L_p s)^2, and 0 for a footprint leaving the bin.
tensor::Tensor placement_features(const PatchBatch& batch);

// Spreads per-pair outputs [P, N] over the action layout [samples, 6*N] (o*N + cell); actions of
// orientations not in `pairs` read `fill`. Differentiable (the gradient of filled entries is dropped).
autograd::Variable pairs_to_actions(const autograd::Variable& outputs, const std::vector<OrientationPair>& pairs,
                                    int samples, float fill);

}  // namespace grevit::bpp::agent
