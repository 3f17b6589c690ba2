#include "bpp/agent/augmentation.h"

#include <algorithm>
#include <array>
#include <stdexcept>

#include "bpp/rng.h"

namespace grevit::bpp::agent {
namespace {

// Every symmetry is "optionally swap the axes, then optionally flip u and/or v":
// (p, q) = swap ? (y, x) : (x, y); u = flip_u ? X-1-p : p; v = flip_v ? Y-1-q : q.
struct Parts {
  bool swap, flip_u, flip_v;
};

Parts parts(Symmetry s) {
  switch (s) {
    case Symmetry::identity: return {false, false, false};
    case Symmetry::rot90: return {true, true, false};
    case Symmetry::rot180: return {false, true, true};
    case Symmetry::rot270: return {true, false, true};
    case Symmetry::mirror_x: return {false, true, false};
    case Symmetry::mirror_y: return {false, false, true};
    case Symmetry::transpose: return {true, false, false};
    case Symmetry::anti_transpose: return {true, true, true};
  }
  throw std::invalid_argument("augmentation: unknown symmetry value " + std::to_string(static_cast<int>(s)));
}

// Cell (x, y) of an X by Y floor -> its cell in the transformed frame.
void map_cell(Symmetry s, int X, int Y, int x, int y, int& u, int& v) {
  const Parts p = parts(s);
  const int a = p.swap ? y : x;
  const int b = p.swap ? x : y;
  u = p.flip_u ? X - 1 - a : a;
  v = p.flip_v ? Y - 1 - b : b;
}

void check_orientations(const char* where, int num_orientations) {
  if (num_orientations != 1 && num_orientations != 2 && num_orientations != 6)
    throw std::invalid_argument(std::string(where) + ": num_orientations must be 1, 2 or 6, got " +
                                std::to_string(num_orientations));
}

void check_symmetry_in(const char* where, const Bin& bin, Symmetry s) {
  if (!symmetry_valid(bin, s))
    throw std::invalid_argument(std::string(where) + ": symmetry " + symmetry_name(s) +
                                " exchanges the x and y axes and needs a square bin floor (X == Y), bin is " +
                                to_string(bin));
}

// Decodes and range-checks an action; returns its oriented extents in `d`.
Action checked_action(const char* where, const Bin& bin, const Block& block, int action, int num_orientations,
                      Dims& d) {
  if (action < 0 || action >= bin.num_actions())
    throw std::invalid_argument(std::string(where) + ": action " + std::to_string(action) + " out of range [0, " +
                                std::to_string(bin.num_actions()) + ") for bin " + to_string(bin));
  const Action a = decode_action(bin, action);
  if (a.o >= num_orientations)
    throw std::invalid_argument(std::string(where) + ": action " + std::to_string(action) + " has orientation " +
                                std::to_string(a.o) + ", not below num_orientations " +
                                std::to_string(num_orientations));
  d = oriented(block, a.o);
  return a;
}

void check_same_bin(const char* where, const Transition& t) {
  if (!(t.state.bin == t.next_state.bin))
    throw std::invalid_argument(std::string(where) + ": state bin " + to_string(t.state.bin) +
                                " differs from next_state bin " + to_string(t.next_state.bin));
}

std::string crop_text(int ox, int oy, int Xc, int Yc) {
  return "crop [" + std::to_string(ox) + ", " + std::to_string(ox + Xc) + ") x [" + std::to_string(oy) + ", " +
         std::to_string(oy + Yc) + ") (origin " + std::to_string(ox) + "," + std::to_string(oy) + ", size " +
         std::to_string(Xc) + "x" + std::to_string(Yc) + ")";
}

}  // namespace

std::string symmetry_name(Symmetry s) {
  switch (s) {
    case Symmetry::identity: return "identity";
    case Symmetry::rot90: return "rot90";
    case Symmetry::rot180: return "rot180";
    case Symmetry::rot270: return "rot270";
    case Symmetry::mirror_x: return "mirror_x";
    case Symmetry::mirror_y: return "mirror_y";
    case Symmetry::transpose: return "transpose";
    case Symmetry::anti_transpose: return "anti_transpose";
  }
  return "symmetry(" + std::to_string(static_cast<int>(s)) + ")";
}

const std::vector<Symmetry>& all_symmetries() {
  static const std::vector<Symmetry> all = {Symmetry::identity, Symmetry::rot90,    Symmetry::rot180,
                                            Symmetry::rot270,   Symmetry::mirror_x, Symmetry::mirror_y,
                                            Symmetry::transpose, Symmetry::anti_transpose};
  return all;
}

bool swaps_axes(Symmetry s) { return parts(s).swap; }

bool symmetry_valid(const Bin& bin, Symmetry s) { return bin.X == bin.Y || !swaps_axes(s); }

std::vector<Symmetry> symmetries_for(const Bin& bin) {
  std::vector<Symmetry> out;
  for (Symmetry s : all_symmetries())
    if (symmetry_valid(bin, s)) out.push_back(s);
  return out;
}

void check_symmetry(const Bin& bin, Symmetry s) { check_symmetry_in("check_symmetry", bin, s); }

Symmetry compose(Symmetry first, Symmetry second) {
  // Probe a 3x3 floor: the composed cell map identifies the symmetry uniquely.
  constexpr int n = 3;
  for (Symmetry c : all_symmetries()) {
    bool same = true;
    for (int x = 0; x < n && same; ++x)
      for (int y = 0; y < n && same; ++y) {
        int u1, v1, u2, v2, uc, vc;
        map_cell(first, n, n, x, y, u1, v1);
        map_cell(second, n, n, u1, v1, u2, v2);
        map_cell(c, n, n, x, y, uc, vc);
        same = (u2 == uc && v2 == vc);
      }
    if (same) return c;
  }
  throw std::logic_error("compose: no symmetry matches (unreachable)");
}

Symmetry inverse(Symmetry s) {
  for (Symmetry c : all_symmetries())
    if (compose(s, c) == Symmetry::identity) return c;
  throw std::logic_error("inverse: no symmetry matches (unreachable)");
}

State transform_state(const State& state, Symmetry s) {
  check_symmetry_in("transform_state", state.bin, s);
  State out(state.bin);
  const int X = state.bin.X, Y = state.bin.Y;
  for (int x = 0; x < X; ++x)
    for (int y = 0; y < Y; ++y) {
      int u, v;
      map_cell(s, X, Y, x, y, u, v);
      out.set_height(u, v, state.height(x, y));
    }
  return out;
}

int transform_orientation(const Block& block, int o, Symmetry s, int num_orientations) {
  check_orientations("transform_orientation", num_orientations);
  if (o < 0 || o >= num_orientations)
    throw std::invalid_argument("transform_orientation: orientation " + std::to_string(o) + " not in [0, " +
                                std::to_string(num_orientations) + ")");
  const int turned = swaps_axes(s) ? (o ^ 1) : o;  // paired convention: o ^ 1 swaps the footprint
  const Dims target = oriented(block, turned);
  for (int c = 0; c < turned; ++c)
    if (oriented(block, c) == target) return c;
  if (turned >= num_orientations)  // one orientation: a turned footprint cannot be placed
    throw std::invalid_argument("transform_orientation: " + symmetry_name(s) + " turns the footprint of a " +
                                std::to_string(block.x) + "x" + std::to_string(block.y) + "x" +
                                std::to_string(block.z) + " block, which one orientation cannot express");
  return turned;
}

int transform_action(const Bin& bin, const Block& block, int action, Symmetry s, int num_orientations) {
  constexpr const char* where = "transform_action";
  check_symmetry_in(where, bin, s);
  check_orientations(where, num_orientations);
  Dims d;
  const Action a = checked_action(where, bin, block, action, num_orientations, d);
  if (a.x + d.w > bin.X || a.y + d.l > bin.Y)
    throw std::invalid_argument(std::string(where) + ": action " + std::to_string(action) + " (o" +
                                std::to_string(a.o) + " at " + std::to_string(a.x) + "," + std::to_string(a.y) +
                                ", footprint " + std::to_string(d.w) + "x" + std::to_string(d.l) +
                                ") is not inside bin " + to_string(bin));
  // Map the two extreme footprint cells; the new min corner is their componentwise minimum.
  int u0, v0, u1, v1;
  map_cell(s, bin.X, bin.Y, a.x, a.y, u0, v0);
  map_cell(s, bin.X, bin.Y, a.x + d.w - 1, a.y + d.l - 1, u1, v1);
  const int u = std::min(u0, u1), v = std::min(v0, v1);
  return encode_action(bin, transform_orientation(block, a.o, s, num_orientations), u, v);
}

Transition transform(const Transition& t, Symmetry s, int num_orientations) {
  check_same_bin("transform", t);
  Transition out = t;
  out.action = transform_action(t.state.bin, t.block, t.action, s, num_orientations);
  out.state = transform_state(t.state, s);
  out.next_state = transform_state(t.next_state, s);
  return out;
}

State crop_state(const State& state, int ox, int oy, int Xc, int Yc) {
  const Bin& bin = state.bin;
  if (Xc < 1 || Yc < 1 || ox < 0 || oy < 0 || ox + Xc > bin.X || oy + Yc > bin.Y) {
    std::string why;
    if (Xc < 1 || Yc < 1)
      why = "crop sides must be >= 1";
    else if (ox < 0 || oy < 0)
      why = "crop origin must be >= 0";
    else
      why = "crop must lie inside the bin floor [0, " + std::to_string(bin.X) + ") x [0, " + std::to_string(bin.Y) +
            ")";
    throw std::invalid_argument("crop_state: " + crop_text(ox, oy, Xc, Yc) + " invalid for bin " + to_string(bin) +
                                ": " + why);
  }
  State out(Bin{Xc, Yc, bin.Z, bin.stability});
  for (int x = 0; x < Xc; ++x)
    for (int y = 0; y < Yc; ++y) out.set_height(x, y, state.height(ox + x, oy + y));
  return out;
}

std::optional<Transition> extract(const Transition& t, int ox, int oy, int Xc, int Yc, int num_orientations) {
  constexpr const char* where = "extract";
  check_same_bin(where, t);
  check_orientations(where, num_orientations);
  Transition out = t;
  out.state = crop_state(t.state, ox, oy, Xc, Yc);  // validates the crop
  Dims d;
  const Action a = checked_action(where, t.state.bin, t.block, t.action, num_orientations, d);
  if (a.x < ox || a.y < oy || a.x + d.w > ox + Xc || a.y + d.l > oy + Yc) return std::nullopt;
  const Bin& small = out.state.bin;
  const int x = a.x - ox, y = a.y - oy;
  if (!orientation_offered(t.block, a.o, num_orientations) || feasible_resting_height(out.state, d, x, y) < 0)
    return std::nullopt;
  out.action = encode_action(small, a.o, x, y);
  out.next_state = crop_state(t.next_state, ox, oy, Xc, Yc);
  if (!out.done) {
    std::array<uint8_t, kNumOrientations * kMaxCells> mask;
    out.done = feasibility_mask(out.next_state, t.next_block, num_orientations, mask.data()) == 0;
  }
  return out;
}

Transition augment(const Transition& t, uint64_t random_bits, int num_orientations, const AugmentOptions& options) {
  constexpr const char* where = "augment";
  if (options.min_crop_side < 1)
    throw std::invalid_argument(std::string(where) + ": min_crop_side must be >= 1, got " +
                                std::to_string(options.min_crop_side));
  if (!(options.extraction_probability >= 0.0 && options.extraction_probability <= 1.0))
    throw std::invalid_argument(std::string(where) + ": extraction_probability must be in [0, 1], got " +
                                std::to_string(options.extraction_probability));
  Rng rng(random_bits);
  const Bin& bin = t.state.bin;
  Symmetry s = Symmetry::identity;
  if (options.symmetries) {
    std::vector<Symmetry> valid = symmetries_for(bin);
    // One orientation: the block cannot turn, so only the symmetries that keep the axes apply.
    if (num_orientations == 1) std::erase_if(valid, swaps_axes);
    s = valid[rng.below(valid.size())];
  }
  Transition out = transform(t, s, num_orientations);
  const double u = static_cast<double>(rng.next() >> 11) * 0x1p-53;  // uniform in [0, 1)
  if (!(u < options.extraction_probability)) return out;

  Dims d;
  const Action a = checked_action(where, bin, out.block, out.action, num_orientations, d);
  const int lo_x = std::min(options.min_crop_side, bin.X), lo_y = std::min(options.min_crop_side, bin.Y);
  int Xc, Yc, ox, oy;
  if (options.crop_around_action) {
    Xc = rng.uniform_int(std::max(lo_x, d.w), bin.X);
    Yc = rng.uniform_int(std::max(lo_y, d.l), bin.Y);
    ox = rng.uniform_int(std::max(0, a.x + d.w - Xc), std::min(a.x, bin.X - Xc));
    oy = rng.uniform_int(std::max(0, a.y + d.l - Yc), std::min(a.y, bin.Y - Yc));
  } else {
    Xc = rng.uniform_int(lo_x, bin.X);
    Yc = rng.uniform_int(lo_y, bin.Y);
    ox = rng.uniform_int(0, bin.X - Xc);
    oy = rng.uniform_int(0, bin.Y - Yc);
  }
  std::optional<Transition> cropped = extract(out, ox, oy, Xc, Yc, num_orientations);
  return cropped ? *cropped : out;
}

}  // namespace grevit::bpp::agent
