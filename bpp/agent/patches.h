// GREViT's input (paper section IV-A): one token per grid cell of the bin.
//
// * State patch of cell (i, j): the L_p x L_p window of the heightmap with its min corner at
//   (i, j), cells outside the bin read -1. Patches overlap: the window moves with stride one, so
//   there are X*Y of them. Heights read (H + S - Z) / S, S = the height scale (the training
//   bin's Z; S = Z gives the paper's H / Z): the lid is at 1 on every bin (network.h says why).
// * Block patch of orientation o: an L_p x L_p zero grid whose w x l cells at the min corner hold
//   the block's height h / S (w, l clipped to L_p). The same for every token of that orientation.
// Height scale 0 divides by each bin's own Z (models written before the scale existed).
// * L_p = floor(max(X, Y) / 2) of the bin the model is trained on; a model keeps its L_p on
//   smaller bins (REFERENCE §4).
// A token of orientation o is [state patch | block patch]: since the embedding is linear, the
// network embeds the two halves separately and adds them, sharing the state half across the six
// orientations.
//
// Scaled patches (reference_side R > 0, the any-bin network): the bin is read in units of
// s = max(1, max(X, Y) / R, Z / height_scale) cells, so that a bin B x B x B with items scaled
// to it reads the same for every B. Sample (u, v) of a patch covers the cells
// [floor(u s), floor((u + 1) s)) along each axis from the token's cell: a state sample is the
// highest cell there (-1 when the square starts outside the bin), a block sample is h times the
// share of the square the footprint covers. Heights read (H + S - Z) / S with S = s *
// height_scale (the lid at 1). At s = 1 these are exactly the cell patches. Beside them the batch
// carries what the coarse samples cannot say exactly, computed on the cells themselves: each
// placement's geometry (placement features, network.h) and each cell's distances to the four
// walls in units of s * R (from its min corner: i / (s R), (X - i) / (s R), likewise in y).
//
// The lattice reading (pitch p > 1, scaled patches only): the sample squares start at
// p floor(u s / p) cells and the attention stencil's offsets are p round(k s / p)
// (kernels::GridNeighbourhood). When the heightmap is constant on every aligned p x p square and
// the bin's floor and the block's sides are multiples of p, a token on the lattice then reads
// exactly what the token of the bin p times smaller (every box p times smaller) reads at s / p:
// a bin of 100 cells whose boxes are multiples of 10 reads as the bin of 10. At p = 1 this is
// the reading above.
#pragma once

#include <vector>

#include "bpp/environment.h"

namespace grevit::bpp::agent {

inline int patch_side_for(const Bin& bin) { return std::max(1, std::max(bin.X, bin.Y) / 2); }
// L_p for a bin whose blocks can have sides up to `largest_block_side` (an item distribution's,
// bpp/items.h): at least floor(max side / 2), and long enough that no block patch is clipped
// (up to the bin's floor, beyond which no block can lie anyway).
inline int patch_side_for(const Bin& bin, int largest_block_side) {
  return std::max(patch_side_for(bin), std::min(largest_block_side, std::max(bin.X, bin.Y)));
}

// Which (sample, orientation) pairs a network evaluates: every offered orientation of a state's
// block (acting, targets), or one chosen orientation per sample (training on taken actions).
struct OrientationPair {
  int sample = 0, orientation = 0;
};

// The number of placement features per (orientation, cell) (network.h lists them).
constexpr int kPlacementFeatures = 6;
constexpr int kWallFeatures = 4;

struct PatchBatch {
  Bin bin;
  int patch_side = 0;
  int height_scale = 0;
  int reference_side = 0;  // 0: cell patches
  float scale = 1.0f;      // s, cells per sample (1 for cell patches)
  int pitch = 1;           // the lattice reading's p (1: off)
  int samples = 0;
  std::vector<float> state_patches;  // [samples, X*Y, L_p*L_p]
  std::vector<float> block_patches;  // [samples, 6, L_p*L_p]
  std::vector<OrientationPair> pairs;
  // Scaled patches only: [X*Y, 4] wall distances, and [samples, 6, X*Y, kPlacementFeatures].
  std::vector<float> walls;
  std::vector<float> placements;
};

// s for a bin read with reference side R and height scale S (scaled patches; 1 when R is 0).
float patch_scale(const Bin& bin, int reference_side, int height_scale);

// The coarsest lattice the state and block lie on that the scaled reading at s can use: the
// largest p <= s dividing X, Y and the block's three sides with the heightmap constant on every
// aligned p x p square (1 when there is none, and for s < 2).
int lattice_pitch(const State& state, const Block& block, float s);

// State patches of one heightmap into out[X*Y * L_p*L_p].
void state_patches(const State& state, int patch_side, int height_scale, float* out);
// Block patch of one orientation into out[L_p*L_p] (Z: the bin's height, used when height_scale is 0).
void block_patch(const Block& block, int orientation, int Z, int patch_side, int height_scale, float* out);

// Patches of a batch of states (all on one bin). pairs left empty. Throws std::invalid_argument
// when the bin is taller than a non-zero height scale (the model never saw such heights; scaled
// patches read any bin), or reference_side > 0 with height_scale 0, or a pitch other than 1
// without scaled patches or above s.
PatchBatch make_patch_batch(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                            int patch_side, int height_scale, int reference_side = 0, int pitch = 1);
// Adds every orientation of each sample whose mask row has a feasible action in it.
// masks: [samples, 6*X*Y] bytes.
void add_feasible_orientations(PatchBatch& batch, const std::vector<const uint8_t*>& masks);

}  // namespace grevit::bpp::agent
