// Item distributions as data: what boxes a user's sequences are made of, read from a JSON file
// (docs/cli.md, "Item distributions"; examples in data/items/). One format for `grevit gen`, `grevit
// train`, the planners' futures and a model's metadata.
//
//   {"kind": "uniform",   "sides": [lo, hi] | {"x": [lo, hi], "y": [..], "z": [..]}, "length": N}
//       i.i.d. blocks, each side uniform in its range (x, then y, then z drawn).
//   {"kind": "uniform",   "side_fractions": [lo, hi], "length": N}
//       the same with every side's range a fraction of the bin (GOPT's protocol: [0.1, 0.5], items
//       scaled with the bin), resolved against the bin each time sequences are drawn: sides in
//       max(1, ceil(lo * B)) .. floor(hi * B), B the bin's smallest floor side, min(X, Y). The
//       smallest floor side, so that the largest block fits the floor either way round (as the
//       built-in range's floor(min side / 2)); the height plays no part, so a tall bin's items stay
//       the floor's. 0 < lo <= hi <= 1; a range with no integer on a bin (0.3..0.35 of 2) is
//       refused naming the field when the bin is met. Products within 1e-9 of an integer count as
//       it (0.1 * 30 is 3.0000000000000004 in doubles, and is 3). Not with "sides".
//       "side_step": f (0 < f <= 1) makes every side a multiple of max(1, round(f * B)) cells: the
//       small bin's items scaled whole ([0.1, 0.5] with step 0.1 is sides 1..5 on bin 10 and
//       10, 20, .. 50 on bin 100), so a bin k times larger holds the same packing k times larger.
//       Without it a large bin's sides are every integer in the range, whose smallest block
//       cannot fill the small gaps that the others leave. With step 1 the draws are the same.
//   {"kind": "catalogue", "boxes": [{"size": [a, b, c], "weight": w}, ...], "length": N}
//       i.i.d. blocks drawn from a list of box sizes (a warehouse's SKUs) with weights (default 1).
//   {"kind": "perfect-fill", "sides": [lo, hi], "count": N, "order": "random" | "bottom-up" | "stacking",
//    "cuts": "guillotine" | "grid"}
//       the bin cut into blocks with sides in lo..hi that fill it exactly. "guillotine" (default):
//       recursive cuts as CUT-1 / CUT-2, each piece cut on its own, until there are exactly N
//       pieces when "count" is given. "grid" (needs "count"): each axis split once into parts of
//       lo..hi, shared by the whole bin, into nx * ny * nz = N blocks (the paper's robot sets:
//       8 blocks, each axis of 8 split as 3+5, 4+4 or 5+3). "bottom-up" is CUT-1's arrival order,
//       "stacking" CUT-2's, "random" a uniform shuffle.
//   {"kind": "mixture", "of": [distribution, ...], "weights": [w, ...]}
//       each sequence drawn from one of the distributions (uniformly unless weighted).
// uniform, catalogue and perfect-fill take "density": [lo, hi] (0 <= lo <= hi, hi > 0), each
// block's density drawn uniformly in (lo, hi] on a grid of 10,000 steps (PCT's setting 3: [0, 1]), or a
// number for one density;
// a catalogue box may give its own "density". Densities are drawn from a stream of their own, so a
// distribution's sizes are the same with or without them. Without "density" every density is 1.
// Every kind takes an optional "name". "sides" left out means the built-in range 2..floor(min side
// / 2) of the bin; "length" left out means ceil(bin volume / smallest block volume), so an i.i.d.
// sequence cannot run out before the bin is full. perfect-fill takes "swap_xy" (default true, as
// the built-in CUT sets: each block arrives with x and y swapped with probability 1/2).
// {"kind": "uniform"}, {"kind": "perfect-fill", "order": "bottom-up"} and {"kind": "perfect-fill",
// "order": "stacking"} are exactly the built-in Random, CUT-1 and CUT-2 (the same sequences for the
// same seed; tests check it).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "bpp/sequences.h"

namespace grevit::bpp {

struct SideRange {
  int lo = 2, hi = 2;
  bool operator==(const SideRange&) const = default;
};

class ItemDistribution {
 public:
  enum class Kind { Uniform, Catalogue, PerfectFill, Mixture };
  enum class FillOrder { BottomUp, Stacking, Random };
  enum class Cuts { Guillotine, Grid };
  struct Box {
    Block size;  // with its density, when the box gives one
    double weight = 1;
    bool has_density = false;
  };

  // Parses the JSON text of a distribution; `source` (a file name) starts every error message,
  // which names the field and what was expected. Throws InputError.
  static ItemDistribution parse(const std::string& json_text, const std::string& source);
  static ItemDistribution read_file(const std::string& path);
  // The built-in Random / CUT-1 / CUT-2, and training's "mixed" (a third of each).
  static ItemDistribution builtin(Dataset dataset);
  static ItemDistribution builtin_mixed();

  // Compact canonical JSON; parse(to_json()) gives an equal distribution.
  std::string to_json() const;
  // "random", "robot-8", ...: the "name" field, or the kind.
  std::string label() const;
  // Whether some block's density can differ from 1 ("density", or a catalogue box's own).
  bool draws_densities() const;
  Kind kind() const { return kind_; }

  // Throws InputError (naming the field) unless every block the distribution can produce fits
  // `bin` in one of its first num_orientations orientations, and a perfect fill can be cut.
  void validate_for(const Bin& bin, int num_orientations) const;
  // One sequence from a sequence seed, and `count` of them (sequence i from sequence_seed(seed, i)).
  std::vector<Block> sequence(const Bin& bin, uint64_t seed) const;
  SequenceSet sequences(const Bin& bin, int count, uint64_t seed) const;
  // What a planner may assume follows the first `seen` blocks of a sequence: an i.i.d. kind gives
  // a whole fresh sequence; a perfect fill the blocks of a fresh one after the first `seen` (its
  // length is known). Deterministic in the seed.
  std::vector<Block> future(const Bin& bin, uint64_t seed, size_t seen) const;
  // True when the block (as it arrives, or with x and y swapped) can come from the distribution.
  bool contains(const Block& block, const Bin& bin) const;
  // The longest side any block can have on `bin` (patch sides must hold it).
  int largest_side(const Bin& bin) const;
  // The most blocks one sequence can have on `bin` (what a set of them may cost, before drawing it).
  int64_t max_sequence_length(const Bin& bin) const;

  bool operator==(const ItemDistribution& other) const { return to_json() == other.to_json(); }

  friend struct ItemDistributionParser;

 private:
  // sides_[axis], side_fractions_ resolved on the bin, or the built-in range. Throws InputError
  // (naming 'side_fractions') when the fractions hold no integer side on the bin.
  SideRange range(int axis, const Bin& bin) const;
  std::vector<Block> sizes(const Bin& bin, uint64_t seed) const;  // a sequence before its densities
  int sequence_length(const Bin& bin) const;
  std::vector<CutPiece> perfect_fill(const Bin& bin, Rng& rng) const;
  const ItemDistribution& pick_part(Rng& rng) const;  // a mixture's part for one sequence

  Kind kind_ = Kind::Uniform;
  std::string name_;
  bool has_sides_ = false;
  SideRange sides_[3];
  // "side_fractions": the sides' range as fractions of the bin's smallest floor side.
  bool has_fractions_ = false;
  double fraction_lo_ = 0, fraction_hi_ = 0;
  double step_fraction_ = 0;  // "side_step": 0 = every integer side
  // The cells every side is a multiple of on `bin` (1 without "side_step").
  int side_step(const Bin& bin) const;
  int length_ = 0;      // 0: enough to fill the bin
  int count_ = 0;       // perfect fill: 0 = as the cutting gives
  FillOrder order_ = FillOrder::Random;
  Cuts cuts_ = Cuts::Guillotine;
  bool swap_xy_ = true;
  std::vector<Box> boxes_;
  // Densities drawn uniformly in (lo, hi] (exactly lo when lo == hi) for the blocks that do not
  // carry their own (a catalogue box's "density"); without "density", every block's is 1.
  bool has_density_ = false;
  double density_lo_ = 1, density_hi_ = 1;
  std::vector<ItemDistribution> parts_;
  std::vector<double> weights_;
};

}  // namespace grevit::bpp
