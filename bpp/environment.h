// The online 3D bin packing environment of the paper (section III), with the stability rule of
// Zhao et al. (REFERENCE section 1) by default and PCT's rule or none as a choice (stability.h).
//
// * Bin (X, Y, Z): X and Y 1..100 cells, Z 1..255, and its stability rule. State = heightmap
//   h[x*Y + y], values 0..Z (and, under the pct rule, the placed boxes with their loads).
// * Block (a, b, c). Orientation convention "paired": o0=(a,b,c) o1=(b,a,c) o2=(a,c,b) o3=(c,a,b)
//   o4=(b,c,a) o5=(c,b,a), each triple = (w along x, l along y, h along z). Two-orientation mode
//   uses o0, o1 only, one-orientation mode o0 only. A 90-degree turn of the bin maps o -> o ^ 1.
// * Action index = o*X*Y + x*Y + y, (x, y) the min-corner cell of the footprint.
// * A placement rests at z = max height over its footprint. It is feasible iff x+w <= X, y+l <= Y,
//   z+h <= Z and it is stable under the bin's rule; under the zhao rule, with s = (footprint cells at height z)/(w*l) and k = number of the 4 corner
//   cells at height z (the four corner look-ups (x,y), (x+w-1,y), (x,y+l-1), (x+w-1,y+l-1),
//   counted as four even when w or l is 1):  s > 0.95, or (k >= 3 and s > 0.85), or
//   (k == 4 and s > 0.50). All thresholds strict; evaluated in exact integer arithmetic.
// * After placing, every footprint cell becomes z + h.
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "bpp/error.h"
#include "bpp/stability.h"

namespace grevit::bpp {

constexpr int kMaxBinSide = 100;    // X and Y
constexpr int kMaxBinHeight = 255;  // Z (heights are bytes)
constexpr int kMaxCells = kMaxBinSide * kMaxBinSide;
constexpr int kNumOrientations = 6;

struct Bin {
  int X = 10, Y = 10, Z = 10;
  Stability stability = Stability::Zhao;
  int cells() const { return X * Y; }
  int volume() const { return X * Y * Z; }
  // Size of the action space (and of every mask): all six orientations, always.
  int num_actions() const { return kNumOrientations * X * Y; }
  bool operator==(const Bin&) const = default;
};

// Throws InputError unless X and Y are in 1..100 and Z in 1..255.
void validate_bin(const Bin& bin);
// "X,Y,Z" -> Bin (validated; the zhao rule). Throws InputError naming the text and what was expected.
Bin parse_bin(const std::string& text);
// "10x10x10" (the sides only: the rule is said apart).
std::string to_string(const Bin& bin);

// A block as it arrives: its three sides (x, y, z as written in a sequence file) and its density
// (mass per cell, > 0; only the pct rule weighs blocks).
struct Block {
  int x = 1, y = 1, z = 1;
  double density = 1.0;
  int volume() const { return x * y * z; }
  bool operator==(const Block&) const = default;
};

// An oriented block: footprint w (along x) by l (along y), height h, and the block's density.
struct Dims {
  int w = 1, l = 1, h = 1;
  double density = 1.0;
  bool operator==(const Dims&) const = default;
};

[[noreturn]] void throw_bad_orientation(int o);
// The extents of `block` in orientation o (0..5), paired convention. Inline: the feasibility
// scans and the Python step call it for every orientation.
inline Dims oriented(const Block& b, int o) {
  switch (o) {
    case 0: return {b.x, b.y, b.z, b.density};
    case 1: return {b.y, b.x, b.z, b.density};
    case 2: return {b.x, b.z, b.y, b.density};
    case 3: return {b.z, b.x, b.y, b.density};
    case 4: return {b.y, b.z, b.x, b.density};
    case 5: return {b.z, b.y, b.x, b.density};
    default: throw_bad_orientation(o);
  }
}

// True iff orientation o is offered for `block` with `num_orientations` (1, 2 or 6) allowed: o is below
// the count and no lower orientation gives the same (w, l, h) triple. Which orientations repeat a
// lower one depends only on which sides are equal (the paired convention above), so it is a
// bit set per pattern of equal sides; tests/bpp checks it against comparing the triples.
inline bool orientation_offered(const Block& block, int o, int num_orientations) {
  if (o < 0 || o >= num_orientations || o >= kNumOrientations) return false;
  const bool xy = block.x == block.y, yz = block.y == block.z, xz = block.x == block.z;
  const unsigned offered = xy && yz ? 0b000001u   // a cube: o0 only
                           : xy     ? 0b001101u   // x = y: o0, o2, o3
                           : yz     ? 0b010011u   // y = z: o0, o1, o4
                           : xz     ? 0b000111u   // x = z: o0, o1, o2
                                    : 0b111111u;  // three different sides: all six
  return (offered >> o & 1u) != 0;
}

// Throws InputError unless num_orientations is 1 (the block as it arrives: o0), 2 (o0, o1: turned
// about the vertical axis) or 6.
void validate_orientations(int num_orientations);

struct Action {
  int o = 0, x = 0, y = 0;
};
inline int encode_action(const Bin& bin, int o, int x, int y) { return (o * bin.X + x) * bin.Y + y; }
inline Action decode_action(const Bin& bin, int action) {
  const int xy = bin.X * bin.Y;
  return {action / xy, (action % xy) / bin.Y, action % bin.Y};
}

// The heights of a bin's cells, h[x*Y + y], followed by 16 zero bytes (the lane scans read a
// row's 16 bytes from any cell). Bins of up to 32 x 32 cells keep them inline, so copying a state
// for search allocates nothing; larger bins on the heap.
class Heightmap {
 public:
  static constexpr int kPadding = 16;
  Heightmap() = default;
  explicit Heightmap(int cells) : cells_(cells) {
    if (cells + kPadding > kInline) heap_.assign(static_cast<size_t>(cells + kPadding), 0);
  }
  uint8_t* data() { return heap_.empty() ? inline_.data() : heap_.data(); }
  const uint8_t* data() const { return heap_.empty() ? inline_.data() : heap_.data(); }
  uint8_t& operator[](size_t i) { return data()[i]; }
  uint8_t operator[](size_t i) const { return data()[i]; }
  int size() const { return cells_; }
  uint8_t* begin() { return data(); }
  uint8_t* end() { return data() + cells_; }
  const uint8_t* begin() const { return data(); }
  const uint8_t* end() const { return data() + cells_; }
  bool operator==(const Heightmap& o) const { return cells_ == o.cells_ && std::equal(begin(), end(), o.begin()); }

 private:
  static constexpr int kInline = 32 * 32 + kPadding;
  int cells_ = 0;
  std::array<uint8_t, kInline> inline_{};
  std::vector<uint8_t> heap_;
};

// The state of a bin: its heightmap and, under the pct rule, its stacking tree. A value type:
// copy it freely for search (a bin of up to 32 x 32 cells under the zhao or none rule allocates
// nothing to copy).
struct State {
  Bin bin;
  Heightmap h{10 * 10};  // the default bin's
  StackingTree stack;  // empty unless bin.stability == Stability::Pct

  State() = default;
  explicit State(const Bin& b);

  int height(int x, int y) const { return h[static_cast<size_t>(x * bin.Y + y)]; }
  // Sets one cell's height (tests and hand-built states; not under the pct rule, whose boxes
  // would no longer match the heightmap).
  void set_height(int x, int y, int v) { h[static_cast<size_t>(x * bin.Y + y)] = static_cast<uint8_t>(v); }
  // Sum of all heights (= occupied volume including lost voids).
  long height_sum() const;
  // Empties the bin.
  void clear();
  bool operator==(const State& o) const { return bin == o.bin && h == o.h && stack == o.stack; }
};

// Geometry of one placement of oriented extents d with min corner (x, y).
struct PlacementCheck {
  bool inside = false;   // x, y >= 0, x+w <= X, y+l <= Y (and w, l, h >= 1)
  int z = 0;             // resting height = max over the footprint (0 when not inside)
  int cells = 0;         // w*l
  int supported = 0;     // footprint cells whose height equals z
  int corners = 0;       // of the four corner look-ups, how many have height z
  double support = 0.0;  // supported / cells
  bool fits_height = false;  // z + h <= Z
  bool stable = false;       // the bin's stability rule
  bool feasible = false;     // inside && fits_height && stable
};

// Evaluates one placement (any extents; no orientation or duplicate logic).
PlacementCheck evaluate_placement(const State& state, const Dims& d, int x, int y);
// Same for block in orientation o (0..5).
PlacementCheck evaluate_placement(const State& state, const Block& block, int o, int x, int y);

// The resting height z of the placement when it is feasible (inside the bin, z + h <= Z and
// stable), else -1: evaluate_placement's `feasible` alone, without the rest of its report (one
// pass over the footprint for z, a second for the support count once z + h fits).
int feasible_resting_height(const State& state, const Dims& d, int x, int y);

// The zhao rule alone, exact: `supported` of `cells` footprint cells at z, `corners` of 4.
bool support_rule(int supported, int cells, int corners);

// Writes the feasibility of all 6*X*Y actions of `block` into mask[0 .. 6*X*Y) (1 feasible, 0 not);
// orientations >= num_orientations and duplicate orientations are 0. When z_out is not null it
// receives the resting height of every action whose footprint fits inside the bin (others 0).
// Returns the number of feasible actions. No allocation; a few microseconds for a 10x10 bin.
int feasibility_mask(const State& state, const Block& block, int num_orientations, uint8_t* mask,
                     uint8_t* z_out = nullptr);
// Clears, in a feasibility mask of `block`, every action whose placement touches nothing along x
// or nothing along y: kept are the placements with a wall or a column above their resting height
// next to the footprint on the -x or +x side, and on the -y or +y side (the block pushed into a
// corner, as a person packs). Returns how many are kept; when none would be, the mask is left as it
// was (and its count returned). On a large floor most feasible actions float between others,
// leaving gaps narrower than any block.
int keep_flush_actions(const State& state, const Block& block, uint8_t* mask);
// Convenience wrapper returning a vector.
std::vector<uint8_t> feasibility_mask(const State& state, const Block& block, int num_orientations);
// A feasible action of `block` (-1 when there is none): the same rule as the mask, stopping at
// the first one it finds, scanning from the bin's far corner. any_feasible_action: whether
// there is one.
int first_feasible_action(const State& state, const Block& block, int num_orientations);
bool any_feasible_action(const State& state, const Block& block, int num_orientations);

// A placed block: min corner (x, y, z) and placed extents (dx, dy, dz), with the action taken.
struct Placement {
  int x = 0, y = 0, z = 0;
  int dx = 0, dy = 0, dz = 0;
  int orientation = 0;
  int action = 0;
  bool operator==(const Placement&) const = default;
};

// Places extents d at (x, y) (no feasibility check beyond the footprint being inside the bin: the
// caller has checked it) and returns the placement; every footprint cell becomes z + h.
Placement apply_placement(State& state, const Dims& d, int x, int y);
// Places block by action index (checked: throws std::invalid_argument when infeasible).
Placement apply_action(State& state, const Block& block, int action, int num_orientations);

// One episode: a block sequence played in arrival order on one bin.
class Environment {
 public:
  explicit Environment(const Bin& bin = Bin{}, int num_orientations = kNumOrientations);

  // Starts an episode on `sequence` (blocks in arrival order). Blocks are not required to fit the
  // bin: a block with no feasible placement simply ends the episode.
  void reset(std::vector<Block> sequence);

  const Bin& bin() const { return state_.bin; }
  int num_orientations() const { return num_orientations_; }
  int num_actions() const { return state_.bin.num_actions(); }
  const State& state() const { return state_; }
  const std::vector<Block>& sequence() const { return sequence_; }
  // Index of the current block in the sequence (= number of blocks placed).
  size_t step_index() const { return placements_.size(); }
  // True when the sequence is exhausted or the current block has no feasible action.
  bool done() const { return done_; }
  // The block to place now; throws std::logic_error when the sequence is exhausted.
  const Block& current_block() const {
    if (placements_.size() >= sequence_.size()) throw_sequence_exhausted();
    return sequence_[placements_.size()];
  }
  // Feasibility mask of the current block (6*X*Y entries; all 0 once done).
  const std::vector<uint8_t>& mask() const {
    ensure_mask();
    return mask_;
  }
  int num_feasible() const {
    ensure_mask();
    return num_feasible_;
  }
  // Whether `action` is feasible now (without computing the mask when it is not there yet).
  bool action_feasible(int action) const;
  // On demand, a step decides the episode's end by the first feasible action it finds and the
  // mask is computed only when mask() or num_feasible() asks for it (a replay, or a policy that
  // reads the heightmap alone, never pays for it). The mask, done() and every step are the same
  // either way. Off by default. On demand, mask() writes the environment's cache: one environment
  // must then not be read from two threads at once.
  void set_mask_on_demand(bool on);
  bool mask_on_demand() const { return mask_on_demand_; }
  // Places the current block; returns the reward (block volume / bin volume). Throws
  // std::logic_error when done and std::invalid_argument when the action is not feasible.
  double step(int action);
  // Placed volume / bin volume.
  double ratio() const { return static_cast<double>(placed_volume_) / state_.bin.volume(); }
  long placed_volume() const { return placed_volume_; }
  const std::vector<Placement>& placements() const { return placements_; }

 private:
  void refresh();
  void ensure_mask() const;
  [[noreturn]] static void throw_sequence_exhausted();
  // On demand: the resting height of the current block b placed by a, or -1 when a's orientation
  // is not offered or the placement is infeasible.
  int offered_resting_height(const Block& b, const Action& a) const;

  State state_;
  int num_orientations_;
  std::vector<Block> sequence_;
  std::vector<Placement> placements_;
  mutable std::vector<uint8_t> mask_;  // with mask_on_demand_, filled by ensure_mask()
  mutable int num_feasible_ = 0;
  mutable bool mask_stale_ = false;
  bool mask_on_demand_ = false;
  long placed_volume_ = 0;
  bool done_ = true;
};

}  // namespace grevit::bpp
