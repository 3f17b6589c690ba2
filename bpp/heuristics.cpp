#include "bpp/heuristics.h"

#include <algorithm>
#include <array>
#include <bitset>
#include <climits>

namespace grevit::bpp {

namespace {

// Lexicographic score: smaller is better; the action index is the final tie-break.
struct Key {
  long a = LONG_MAX, b = LONG_MAX, c = LONG_MAX;
  int action = INT_MAX;
  bool operator<(const Key& o) const {
    if (a != o.a) return a < o.a;
    if (b != o.b) return b < o.b;
    if (c != o.c) return c < o.c;
    return action < o.action;
  }
};

int footprint_max(const State& s, int x, int y, const Dims& d) {
  const int Y = s.bin.Y;
  int z = 0;
  for (int i = x; i < x + d.w; ++i) {
    const uint8_t* r = s.h.data() + i * Y + y;
    for (int j = 0; j < d.l; ++j) z = std::max(z, static_cast<int>(r[j]));
  }
  return z;
}

struct OrientedBlock {
  std::array<Dims, kNumOrientations> dims;
  explicit OrientedBlock(const Block& b) {
    for (int o = 0; o < kNumOrientations; ++o) dims[static_cast<size_t>(o)] = oriented(b, o);
  }
  const Dims& operator[](int o) const { return dims[static_cast<size_t>(o)]; }
};

// PCT's enumeration order of the six orientations (its rot 0..5 read in our paired convention):
// (a,b,c), (b,a,c), (b,c,a), (c,b,a), (a,c,b), (c,a,b) = o0, o1, o4, o5, o2, o3.
constexpr std::array<int, kNumOrientations> kPctRank{0, 1, 4, 5, 2, 3};

// HM's and DBL's tie-break after their score, as PCT's loops (x outer, then y, then rotation,
// first strictly better kept) resolve it: smaller x + y, then smaller x, then PCT's orientation order.
long pct_tie(int x, int o) { return static_cast<long>(x) * kNumOrientations + kPctRank[static_cast<size_t>(o)]; }

// PCT's released heuristics scan x in [0, X - a], y in [0, Y - b] with (a, b, c) the block as it
// arrives, whatever the orientation tried there.
bool in_arrival_range(const Bin& bin, const Block& block, int x, int y) {
  return x <= bin.X - block.x && y <= bin.Y - block.y;
}

int dbl_choice(const State& state, const Block& block, const uint8_t* mask, bool pct) {
  const Bin& bin = state.bin;
  const int XY = bin.cells();
  const OrientedBlock ob(block);
  Key best;
  for (int a = 0; a < kNumOrientations * XY; ++a) {
    if (!mask[a]) continue;
    const int o = a / XY, x = (a % XY) / bin.Y, y = a % bin.Y;
    if (pct && !in_arrival_range(bin, block, x, y)) continue;
    const Key k{footprint_max(state, x, y, ob[o]), x + y, pct ? pct_tie(x, o) : 0, a};
    if (k < best) best = k;
  }
  if (best.action == INT_MAX && pct) return dbl_choice(state, block, mask, false);
  return best.action == INT_MAX ? kNoPlacement : best.action;
}

int hm_choice(const State& state, const Block& block, const uint8_t* mask, bool pct) {
  const Bin& bin = state.bin;
  const int X = bin.X, Y = bin.Y, XY = bin.cells();
  // 2D prefix sums: P[(i)*(Y+1) + j] = sum of H over [0,i) x [0,j).
  std::array<int, (kMaxBinSide + 1) * (kMaxBinSide + 1)> P;
  const int S = Y + 1;
  for (int j = 0; j <= Y; ++j) P[static_cast<size_t>(j)] = 0;
  for (int i = 1; i <= X; ++i) {
    int row = 0;
    P[static_cast<size_t>(i * S)] = 0;
    for (int j = 1; j <= Y; ++j) {
      row += state.h[static_cast<size_t>((i - 1) * Y + (j - 1))];
      P[static_cast<size_t>(i * S + j)] = P[static_cast<size_t>((i - 1) * S + j)] + row;
    }
  }
  const OrientedBlock ob(block);
  Key best;
  for (int a = 0; a < kNumOrientations * XY; ++a) {
    if (!mask[a]) continue;
    const int o = a / XY, x = (a % XY) / Y, y = a % Y;
    if (pct && !in_arrival_range(bin, block, x, y)) continue;
    const Dims& d = ob[o];
    const int z = footprint_max(state, x, y, d);
    const int sum = P[static_cast<size_t>((x + d.w) * S + y + d.l)] - P[static_cast<size_t>(x * S + y + d.l)] -
                    P[static_cast<size_t>((x + d.w) * S + y)] + P[static_cast<size_t>(x * S + y)];
    const long increase = static_cast<long>(d.w) * d.l * (z + d.h) - sum;
    const Key k{increase, x + y, pct ? pct_tie(x, o) : 0, a};
    if (k < best) best = k;
  }
  if (best.action == INT_MAX && pct) return hm_choice(state, block, mask, false);
  return best.action == INT_MAX ? kNoPlacement : best.action;
}

}  // namespace

int DeepestBottomLeft::choose(const State& state, const Block& block, const uint8_t* mask) {
  return dbl_choice(state, block, mask, pct_);
}

int HeightmapMinimization::choose(const State& state, const Block& block, const uint8_t* mask) {
  return hm_choice(state, block, mask, pct_);
}

int CornerPoints::choose(const State& state, const Block& block, const uint8_t* mask) {
  const Bin& bin = state.bin;
  const int X = bin.X, Y = bin.Y, XY = bin.cells();
  // M[x][y] = max H over i >= x, j >= y (the staircase envelope test: (x,y) in E_z iff M > z).
  std::array<uint8_t, kMaxCells> M;
  for (int x = X - 1; x >= 0; --x) {
    for (int y = Y - 1; y >= 0; --y) {
      int m = state.height(x, y);
      if (x + 1 < X) m = std::max(m, static_cast<int>(M[static_cast<size_t>((x + 1) * Y + y)]));
      if (y + 1 < Y) m = std::max(m, static_cast<int>(M[static_cast<size_t>(x * Y + y + 1)]));
      M[static_cast<size_t>(x * Y + y)] = static_cast<uint8_t>(m);
    }
  }
  std::bitset<kMaxBinSide + 1> present;
  present.set(0);
  for (int i = 0; i < XY; ++i) present.set(state.h[static_cast<size_t>(i)]);
  // Candidate cells: the corner points of every level (a cell may be one on several levels).
  std::bitset<kMaxCells> corner;
  for (int z = 0; z < bin.Z; ++z) {
    if (!present.test(static_cast<size_t>(z))) continue;
    for (int x = 0; x < X; ++x) {
      for (int y = 0; y < Y; ++y) {
        if (M[static_cast<size_t>(x * Y + y)] > z) continue;
        if (x > 0 && M[static_cast<size_t>((x - 1) * Y + y)] <= z) continue;
        if (y > 0 && M[static_cast<size_t>(x * Y + y - 1)] <= z) continue;
        corner.set(static_cast<size_t>(x * Y + y));
      }
    }
  }
  const OrientedBlock ob(block);
  Key best;
  for (int cell = 0; cell < XY; ++cell) {
    if (!corner.test(static_cast<size_t>(cell))) continue;
    const int x = cell / Y, y = cell % Y;
    for (int o = 0; o < kNumOrientations; ++o) {
      const int a = encode_action(bin, o, x, y);
      if (!mask[a]) continue;
      const Key k{footprint_max(state, x, y, ob[o]), x + y, 0, a};
      if (k < best) best = k;
    }
  }
  return best.action == INT_MAX ? kNoPlacement : best.action;
}

void ExtremePoints::reset(const Bin&, int) { points_.assign(1, Point{0, 0, 0}); }

int ExtremePoints::choose(const State& state, const Block& block, const uint8_t* mask) {
  const Bin& bin = state.bin;
  const OrientedBlock ob(block);
  Key best;
  std::bitset<kMaxCells> seen;
  for (const Point& p : points_) {
    if (p.x >= bin.X || p.y >= bin.Y) continue;
    const int cell = p.x * bin.Y + p.y;
    if (seen.test(static_cast<size_t>(cell))) continue;  // same (x, y): same drops
    seen.set(static_cast<size_t>(cell));
    for (int o = 0; o < kNumOrientations; ++o) {
      const int a = encode_action(bin, o, p.x, p.y);
      if (!mask[a]) continue;
      const Dims& d = ob[o];
      const int z = footprint_max(state, p.x, p.y, d);
      int rsx = 0, rsy = 0;
      while (p.x + rsx < bin.X && state.height(p.x + rsx, p.y) <= z) ++rsx;
      while (p.y + rsy < bin.Y && state.height(p.x, p.y + rsy) <= z) ++rsy;
      const long merit = (rsx - d.w) + (rsy - d.l) + (bin.Z - z - d.h);
      const Key k{merit, z, p.x + p.y, a};
      if (k < best) best = k;
    }
  }
  return best.action == INT_MAX ? kNoPlacement : best.action;
}

void ExtremePoints::observe(const State& after, const Placement& pl) {
  const Bin& bin = after.bin;
  const int top = pl.z + pl.dz;
  std::erase_if(points_, [&](const Point& p) {
    return p.x >= pl.x && p.x < pl.x + pl.dx && p.y >= pl.y && p.y < pl.y + pl.dy && p.z < top;
  });
  auto add = [&](int x, int y, int z) {
    if (x < 0 || y < 0 || x >= bin.X || y >= bin.Y || z >= bin.Z) return;
    const Point q{x, y, z};
    if (std::find(points_.begin(), points_.end(), q) == points_.end()) points_.push_back(q);
  };
  auto slide_y = [&](int x, int y, int level) {  // along -y at `level` up to a higher column or wall
    while (y > 0 && after.height(x, y - 1) <= level) --y;
    return y;
  };
  auto slide_x = [&](int x, int y, int level) {
    while (x > 0 && after.height(x - 1, y) <= level) --x;
    return x;
  };
  const int ex = pl.x + pl.dx, ey = pl.y + pl.dy;
  if (ex < bin.X) {
    add(ex, slide_y(ex, pl.y, pl.z), pl.z);
    add(ex, pl.y, after.height(ex, pl.y));
  }
  if (ey < bin.Y) {
    add(slide_x(pl.x, ey, pl.z), ey, pl.z);
    add(pl.x, ey, after.height(pl.x, ey));
  }
  add(slide_x(pl.x, pl.y, top), pl.y, top);
  add(pl.x, slide_y(pl.x, pl.y, top), top);
}

void EmptyMaximalSpaces::reset(const Bin& bin, int) {
  spaces_.assign(1, Space{0, 0, 0, bin.X, bin.Y, bin.Z});
  initialised_ = true;
}

namespace {

using Space = EmptyMaximalSpaces::Space;

bool intersects(const Space& s, const Space& o) {
  return s.x1 < o.x2 && o.x1 < s.x2 && s.y1 < o.y2 && o.y1 < s.y2 && s.z1 < o.z2 && o.z1 < s.z2;
}

bool contains(const Space& outer, const Space& inner) {
  return outer.x1 <= inner.x1 && outer.y1 <= inner.y1 && outer.z1 <= inner.z1 && inner.x2 <= outer.x2 &&
         inner.y2 <= outer.y2 && inner.z2 <= outer.z2;
}

// The remainders of s outside the box o (s and o intersect), passed to f. o always starts at z = 0.
template <class F>
void split(const Space& s, const Space& o, F&& f) {
  if (o.x1 > s.x1) f(Space{s.x1, s.y1, s.z1, o.x1, s.y2, s.z2});
  if (o.x2 < s.x2) f(Space{o.x2, s.y1, s.z1, s.x2, s.y2, s.z2});
  if (o.y1 > s.y1) f(Space{s.x1, s.y1, s.z1, s.x2, o.y1, s.z2});
  if (o.y2 < s.y2) f(Space{s.x1, o.y2, s.z1, s.x2, s.y2, s.z2});
  if (o.z2 < s.z2) f(Space{s.x1, s.y1, o.z2, s.x2, s.y2, s.z2});
  if (o.z1 > s.z1) f(Space{s.x1, s.y1, s.z1, s.x2, s.y2, o.z1});
}

}  // namespace

int EmptyMaximalSpaces::choose(const State& state, const Block& block, const uint8_t* mask) {
  const Bin& bin = state.bin;
  if (!initialised_) reset(bin, kNumOrientations);
  const OrientedBlock ob(block);
  // Spaces in deepest-bottom-left order of their min corner: lower z1, then x1 + y1, then x1.
  std::vector<const Space*> order;
  order.reserve(spaces_.size());
  for (const Space& e : spaces_) order.push_back(&e);
  std::stable_sort(order.begin(), order.end(), [](const Space* a, const Space* b) {
    if (a->volume() != b->volume()) return a->volume() > b->volume();
    if (a->z1 != b->z1) return a->z1 < b->z1;
    if (a->x1 + a->y1 != b->x1 + b->y1) return a->x1 + a->y1 < b->x1 + b->y1;
    return a->x1 < b->x1;
  });
  Key best;
  for (const Space* ep : order) {
    const Space& e = *ep;
    if (e.x1 >= bin.X || e.y1 >= bin.Y) continue;
    for (int o = 0; o < kNumOrientations; ++o) {
      const Dims& d = ob[o];
      if (d.w > e.x2 - e.x1 || d.l > e.y2 - e.y1 || d.h > e.z2 - e.z1) continue;
      const int a = encode_action(bin, o, e.x1, e.y1);
      if (!mask[a]) continue;
      const int z = footprint_max(state, e.x1, e.y1, d);
      const Space col{e.x1, e.y1, 0, e.x1 + d.w, e.y1 + d.l, z + d.h};
      long largest = 0;
      for (const Space& s : spaces_) {
        if (!intersects(s, col)) {
          largest = std::max(largest, s.volume());
        } else {
          split(s, col, [&](const Space& r) { largest = std::max(largest, r.volume()); });
        }
      }
      const Key k{-largest, z, e.x1 + e.y1, a};
      if (k < best) best = k;
    }
    if (best.action != INT_MAX) return best.action;  // the first space that takes the block
  }
  return kNoPlacement;
}

void EmptyMaximalSpaces::observe(const State& after, const Placement& pl) {
  if (!initialised_) reset(after.bin, kNumOrientations);
  const Space col{pl.x, pl.y, 0, pl.x + pl.dx, pl.y + pl.dy, pl.z + pl.dz};
  std::vector<Space> next;
  std::vector<Space> fresh;
  next.reserve(spaces_.size() + 8);
  for (const Space& s : spaces_) {
    if (!intersects(s, col)) {
      next.push_back(s);
    } else {
      split(s, col, [&](const Space& r) { fresh.push_back(r); });
    }
  }
  // Keep only maximal new spaces (a remainder inside a surviving or another new space is dropped).
  for (size_t i = 0; i < fresh.size(); ++i) {
    const Space& r = fresh[i];
    bool dominated = false;
    for (const Space& s : next) {
      if (contains(s, r)) {
        dominated = true;
        break;
      }
    }
    for (size_t j = 0; j < fresh.size() && !dominated; ++j) {
      if (j == i) continue;
      if (contains(fresh[j], r) && (!(fresh[j] == r) || j < i)) dominated = true;
    }
    if (!dominated) next.push_back(r);
  }
  spaces_ = std::move(next);
}

const std::vector<std::string>& heuristic_names() {
  static const std::vector<std::string> names{"cp", "ep", "ems", "hm", "dbl", "hm-full", "dbl-full"};
  return names;
}

std::unique_ptr<PlacementPolicy> make_heuristic(const std::string& name) {
  if (name == "hm") return std::make_unique<HeightmapMinimization>(true);
  if (name == "dbl") return std::make_unique<DeepestBottomLeft>(true);
  if (name == "hm-full") return std::make_unique<HeightmapMinimization>(false);
  if (name == "dbl-full") return std::make_unique<DeepestBottomLeft>(false);
  if (name == "cp") return std::make_unique<CornerPoints>();
  if (name == "ep") return std::make_unique<ExtremePoints>();
  if (name == "ems") return std::make_unique<EmptyMaximalSpaces>();
  std::string valid;
  for (const auto& n : heuristic_names()) valid += (valid.empty() ? "" : ", ") + n;
  throw InputError("heuristic '" + name + "': expected one of " + valid);
}

}  // namespace grevit::bpp
