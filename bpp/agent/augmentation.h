// Bin packing data augmentation (paper section V-B; REFERENCE section 6): the symmetries of the bin
// floor (rotation-type augmentation) and crops of the heightmap (extraction-type augmentation),
// applied to the state, the action and the next state of a transition together.
//
// Frames. Cell (x, y) covers [x, x+1) x [y, y+1); a placement's footprint w x l (w along x, l along
// y) sits at its min-corner cell (x, y). A symmetry maps the cell (x, y) of the original heightmap to
// the cell (u, v) of the transformed one (X by Y bin):
//   identity        (x, y)
//   rot90           (X-1-y, x)        H'[u][v] = H[v][X-1-u]     footprint (l, w)
//   rot180          (X-1-x, Y-1-y)    H'[u][v] = H[X-1-u][Y-1-v]
//   rot270          (y, X-1-x)        H'[u][v] = H[X-1-v][u]     footprint (l, w)
//   mirror_x        (X-1-x, y)        flips the x axis (x' = X - x - w)
//   mirror_y        (x, Y-1-y)        flips the y axis (y' = Y - y - l)
//   transpose       (y, x)            footprint (l, w)
//   anti_transpose  (X-1-y, X-1-x)    footprint (l, w)
// so a placement (w, l) at (x, y) maps to, e.g., rot90: x' = X - y - l, y' = x with footprint (l, w).
// The four symmetries that swap the axes (rot90, rot270, transpose, anti_transpose) exist only for a
// square bin (X == Y); a non-square bin has identity, rot180, mirror_x, mirror_y. Asking for an
// axis-swapping symmetry of a non-square bin throws std::invalid_argument.
//
// Orientations. With the paired convention (bpp/environment.h) swapping the footprint is o -> o ^ 1.
// A block with equal sides offers only the lowest orientation index among those giving the same
// (w, l, h) triple (orientation_offered), so a transformed action is re-expressed with that
// canonical index: e.g. the block (2, 2, 3) in o1 is offered as o0. With two orientations (o0, o1)
// every symmetry keeps the orientation within o0/o1; with one orientation augment() draws only
// the symmetries that keep the axes.
//
// The stability rule, the resting height and the height limit depend only on the heights of the
// footprint cells and on which of them are corners, all of which a symmetry preserves: the feasible
// actions of the transformed state are exactly the transformed feasible actions, and applying the
// transformed action to the transformed state gives the transformed next state (tests check this
// against the environment on played episodes).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "bpp/agent/transition.h"
#include "bpp/environment.h"

namespace grevit::bpp::agent {

enum class Symmetry { identity, rot90, rot180, rot270, mirror_x, mirror_y, transpose, anti_transpose };

constexpr int kNumSymmetries = 8;

// "identity", "rot90", ..., "anti_transpose".
std::string symmetry_name(Symmetry s);
// All eight, in enum order.
const std::vector<Symmetry>& all_symmetries();
// True iff s exchanges the x and y axes (rot90, rot270, transpose, anti_transpose).
bool swaps_axes(Symmetry s);
// True iff s maps the bin onto itself: every symmetry for a square floor, otherwise only those that
// keep the axes.
bool symmetry_valid(const Bin& bin, Symmetry s);
// The valid symmetries of the bin, in enum order (8 for X == Y, else identity, rot180, mirror_x,
// mirror_y).
std::vector<Symmetry> symmetries_for(const Bin& bin);
// Throws std::invalid_argument naming the symmetry and the bin unless symmetry_valid(bin, s).
void check_symmetry(const Bin& bin, Symmetry s);

// Composition: the symmetry equal to applying `first`, then `second` (on a square bin).
Symmetry compose(Symmetry first, Symmetry second);
// The symmetry that undoes s.
Symmetry inverse(Symmetry s);

// The transformed heightmap (same bin). Throws std::invalid_argument for an invalid symmetry.
State transform_state(const State& state, Symmetry s);

// The canonical orientation of `block` that gives the extents (w, l, h) of orientation o after the
// symmetry: o itself or o ^ 1 when s swaps the axes, then lowered to the first orientation with the
// same extents. Throws std::invalid_argument unless 0 <= o < num_orientations (1, 2 or 6), and when
// one orientation cannot express the turned footprint (an axis-swapping symmetry, x != y).
int transform_orientation(const Block& block, int o, Symmetry s, int num_orientations);

// The action index, in the transformed frame, of `action` (o*X*Y + x*Y + y in `bin`) for `block`:
// the same physical placement, with the canonical orientation. Throws std::invalid_argument when the
// symmetry is invalid for the bin, num_orientations is not 1, 2 or 6, the action is out of range, its
// orientation is not below num_orientations, or its footprint is not inside the bin.
int transform_action(const Bin& bin, const Block& block, int action, Symmetry s, int num_orientations);

// The transition seen in the transformed frame: state, action and next_state transformed; block,
// next_block, reward and done unchanged. Throws std::invalid_argument as transform_action, and when
// state and next_state have different bins.
Transition transform(const Transition& t, Symmetry s, int num_orientations);

// Extraction. The crop [ox, ox+Xc) x [oy, oy+Yc) of the heightmap, moved to the origin, is the state
// of the smaller bin (Xc, Yc, Z). Throws std::invalid_argument (naming the crop and the bin) unless
// Xc, Yc >= 1, ox, oy >= 0, ox + Xc <= X and oy + Yc <= Y.
State crop_state(const State& state, int ox, int oy, int Xc, int Yc);

// The transition seen in the crop: state and next_state cropped, action (o, x, y) -> (o, x-ox, y-oy)
// encoded for the smaller bin. Returns nullopt when the footprint of the action is not fully inside
// the crop, or when the action is not feasible in the cropped state (this cannot happen for a
// feasible original action whose footprint is inside the crop: the resting height, the support and
// the corners depend only on the footprint cells, and Z is kept).
// * reward is unchanged: it stays the block volume over the volume of the ORIGINAL bin (the bin the
//   episode ran in), by design, so that augmented returns are on the same scale as real ones.
// * done = t.done OR next_block has no feasible placement in the cropped next state (the crop is a
//   smaller bin, so the episode may end there).
// Throws std::invalid_argument for bad crop arguments, a bad num_orientations or an action out of
// range.
std::optional<Transition> extract(const Transition& t, int ox, int oy, int Xc, int Yc, int num_orientations);

struct AugmentOptions {
  // Draw one of symmetries_for(bin) uniformly (identity included); false: identity only.
  bool symmetries = true;
  // Probability of also extracting a crop (after the symmetry).
  double extraction_probability = 0.0;
  // Smallest crop side; clamped to the bin side (a side shorter than it is never cropped). Crop
  // sides are drawn uniformly in [min(min_crop_side, side), side].
  int min_crop_side = 5;
  // false: the crop offsets are drawn uniformly over the bin, and a crop that does not contain the
  // action's footprint falls back to the symmetry alone. true: the crop sides are at least the
  // footprint's and the offsets are drawn uniformly among those whose crop contains the footprint,
  // so the extraction always succeeds.
  bool crop_around_action = false;
};

// One random augmentation of t, a deterministic function of random_bits (the bits are expanded by
// splitmix64, so any 64-bit value, e.g. consecutive integers, is a fine seed): a symmetry drawn
// uniformly from symmetries_for(bin) (when options.symmetries), then, with probability
// options.extraction_probability, a crop (see AugmentOptions); when the chosen crop does not contain
// the footprint the result is the symmetry alone. Throws std::invalid_argument for bad options
// (min_crop_side < 1, probability outside [0, 1]) and as transform().
Transition augment(const Transition& t, uint64_t random_bits, int num_orientations,
                   const AugmentOptions& options = {});

}  // namespace grevit::bpp::agent
