// The placements file that `grevit eval --placements` writes, read back and replayed.
//
// CSV, header "sequence,step,x,y,z,dx,dy,dz": one row per placed block, in placement order;
// (x, y, z) is the block's min corner and (dx, dy, dz) its placed extents. Step k of a sequence is
// the k-th block of that sequence in its sequence file (an episode places blocks in arrival order
// until one does not fit), so steps run 0, 1, 2, ... within a sequence. A sequence whose first
// block did not fit has no rows.
#pragma once

#include <iosfwd>
#include <map>
#include <string>
#include <vector>

#include "bpp/environment.h"

namespace grevit::bpp {

// Placements by sequence id (only `x, y, z, dx, dy, dz` are filled; orientation and action are 0).
using PlacementSet = std::map<long, std::vector<Placement>>;

// Parses a placements file; `source` names it in error messages. Checks the header, that every
// row has 8 non-negative integers, that sequence ids do not decrease and that the steps of a
// sequence run 0, 1, 2, ... Throws InputError naming the source, the line and what was expected.
PlacementSet read_placements(std::istream& in, const std::string& source);
PlacementSet read_placements_file(const std::string& path);

// Replays `placements` of `blocks` (one sequence) in `bin` and returns the heightmap after the
// first `steps` of them (all when steps < 0). Every placement must be one orientation of its block,
// inside the bin, resting where it says (z = the highest cell under its footprint) and feasible
// under the bin's stability rule (blocks weighed by their densities); otherwise throws InputError naming `source`, the sequence, the step and
// what is wrong. There must be no more placements than blocks.
State replay_placements(const Bin& bin, const std::vector<Block>& blocks, const std::vector<Placement>& placements,
                        const std::string& source, long sequence, long steps = -1);

}  // namespace grevit::bpp
