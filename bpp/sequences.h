// Block sequences (paper section VI-A; REFERENCE section 2): Random, CUT-1 and CUT-2 generators and
// the sequence file format.
//
// Sides are drawn from 2..floor(min(X, Y, Z) / 2) (2..5 for a 10x10x10 bin).
// * Random: i.i.d. blocks, each side uniform in the range; ceil(X*Y*Z / 8) blocks per sequence, so a
//   sequence cannot run out before the bin is full (no block is smaller than 8 cells).
// * CUT-1 / CUT-2: the full bin is cut recursively. While a piece has a side longer than the max
//   side, one of those axes is picked uniformly and cut at a uniform position that leaves both
//   parts decomposable (>= 2 cells; and even when the max side is 2, since then only even lengths
//   split into sides of 2). CUT-1 emits the pieces sorted by the z of their min corner (shuffled first,
//   so that pieces of one z level come in random order). CUT-2 emits a random stacking order: a piece is a candidate once every cell
//   under its footprint is filled exactly up to its bottom z; the next one is drawn uniformly from
//   the candidates. In both, as in Zhao's generator, an emitted piece has its x and y sides swapped
//   with probability 1/2 (so the arrival orientation does not give away the cut orientation).
//   Total volume = bin volume exactly.
// Every sequence i of a set generated from seed S uses its own stream, sequence_seed(S, i).
//
// Sequence file: CSV, header "sequence,x,y,z", one row per block in arrival order; sequence ids are
// 0-based, contiguous and non-decreasing. Sides are 1..255. With the header
// "sequence,x,y,z,density" every row has a fifth field, the block's density (a positive number:
// mass per cell, weighed by the pct stability rule); without it every density is 1.
#pragma once

#include <cstdint>
#include <iosfwd>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "bpp/environment.h"
#include "bpp/rng.h"

namespace grevit::bpp {

enum class Dataset { Random, Cut1, Cut2 };

// "random" | "cut1" | "cut2" (also "cut-1", "cut-2"). Throws InputError listing the valid names.
Dataset parse_dataset(const std::string& name);
std::string dataset_name(Dataset d);          // "random", "cut1", "cut2"
std::string dataset_display_name(Dataset d);  // "Random", "CUT-1", "CUT-2"

// Largest block side for the bin: floor(min side / 2). Throws InputError when below 2.
int max_block_side(const Bin& bin);

// A piece of a cut bin: min corner and extents in the bin frame, and the block as emitted (extents,
// x and y swapped when `swapped`).
struct CutPiece {
  int x = 0, y = 0, z = 0;
  int dx = 0, dy = 0, dz = 0;
  bool swapped = false;
  Block block() const { return swapped ? Block{dy, dx, dz} : Block{dx, dy, dz}; }
};

// Number of blocks of a Random sequence for the bin: ceil(X*Y*Z / 8).
int random_sequence_length(const Bin& bin);

std::vector<Block> generate_random(const Bin& bin, uint64_t seed);
// CUT-1 / CUT-2 pieces in emission order (dataset must be Cut1 or Cut2). Throws InputError when the
// bin cannot be cut into blocks of the side range.
std::vector<CutPiece> generate_cut(const Bin& bin, Dataset dataset, uint64_t seed);
// The cutting behind CUT-1 / CUT-2 and the perfect-fill item sets (bpp/items.h), for any side range:
// true iff a length splits into parts of lo..hi.
bool decomposable(int len, int lo, int hi);
// Cuts the whole bin recursively until every piece has all sides <= hi, each cut on a uniformly
// picked over-long axis at a uniform position that leaves both parts decomposable. Pieces in the
// order of the recursion. Throws InputError when a bin side cannot be cut into lo..hi.
std::vector<CutPiece> cut_bin(const Bin& bin, int lo, int hi, Rng& rng);
// Piece p cut across `axis` (0 x, 1 y, 2 z) at `at` cells from its min corner: (low part, high part).
std::pair<CutPiece, CutPiece> split_piece(const CutPiece& p, int axis, int at);
// CUT-1's order (shuffled, then stably sorted by min-corner z) and CUT-2's (random stacking), each
// drawing an x/y swap per piece when swap_xy.
void order_bottom_up(std::vector<CutPiece>& pieces, bool swap_xy, Rng& rng);
void order_stacking(const Bin& bin, std::vector<CutPiece>& pieces, bool swap_xy, Rng& rng);
// One sequence of the dataset from a sequence seed.
std::vector<Block> generate_sequence(Dataset dataset, const Bin& bin, uint64_t seed);
// `count` sequences: sequence i from sequence_seed(seed, i).
std::vector<std::vector<Block>> generate_sequences(Dataset dataset, const Bin& bin, int count, uint64_t seed);

using SequenceSet = std::vector<std::vector<Block>>;

// The largest block side a sequence file holds (the tallest bin's height).
constexpr int kMaxBlockSide = kMaxBinHeight;

// Writes the density column only when some block's density is not 1. Throws InputError (naming
// the sequence and block) for what read_sequences would refuse: an empty sequence, a side outside
// 1..255, a density that is not a positive finite number.
void write_sequences(std::ostream& out, const SequenceSet& set);
void write_sequences_file(const std::string& path, const SequenceSet& set);
// The two parts of write_sequences, for a writer that streams sequences as it draws them
// (`grevit gen`): the header, with or without the density column, and sequence `id`'s rows. They
// check nothing: the caller's blocks must be ones read_sequences accepts.
void write_sequences_header(std::ostream& out, bool with_density);
void write_sequence_rows(std::ostream& out, size_t id, const std::vector<Block>& sequence, bool with_density);
// Shortest decimal text of a density that reads back to the same double.
std::string format_density(double density);
// Parses a sequence file; `source` names it in error messages. With a bin, every block must fit the
// bin in some orientation (every side <= the largest bin side, and sorted sides <= sorted bin sides).
SequenceSet read_sequences(std::istream& in, const std::string& source, const std::optional<Bin>& bin = {});
SequenceSet read_sequences_file(const std::string& path, const std::optional<Bin>& bin = {});

}  // namespace grevit::bpp
