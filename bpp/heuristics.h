// Heuristic placement policies of the paper's Table I (REFERENCE section 3): CP, EP, EMS, HM, DBL.
// All are deterministic; each documents its rule and tie-breaks. Every comparison ends in the lower
// action index, so equal scores never depend on iteration details.
//
// HM  (height-map minimisation, Wang & Hauser 2019): the feasible (o, x, y) that least increases the
//     sum of the heightmap, i.e. minimises w*l*(z+h) - sum of H over the footprint.
// DBL (deepest-bottom-left, Karabulut & Inceoglu 2004): the feasible (o, x, y) with the lowest
//     resting z (PCT's x + y + 100 z score).
// Each in two readings:
//   "hm", "dbl" — as PCT's released heuristic code (the paper's Table I baselines come from it):
//     positions are scanned only over x in [0, X - a], y in [0, Y - b] for the block as it
//     arrives (a, b, c), whatever orientation is tried there, and ties are what its loops keep
//     (x outer, then y, then its rotation order, first strictly better score): smaller x + y,
//     then smaller x, then orientations in the order o0, o1, o4, o5, o2, o3. When nothing in that
//     range is feasible PCT ends the episode; here the full reading decides instead.
//   "hm-full", "dbl-full" — every feasible (o, x, y); ties: smaller x + y, then lower action index.
//   Measured on the shipped bin-10 sets (docs/results.md), the PCT reading lands within 0.01 of the paper's
//   HM and 0.03 of its DBL; the full reading packs better (HM +0.02).
// CP  (corner points, Martello, Pisinger & Vigo 2000): recomputed from the heightmap at every step.
//     For each level z in {0} u {heights present}, the packed envelope is the staircase
//     E_z = {(x, y): some cell (i, j) with i >= x, j >= y has H > z} (everything behind a packed
//     column counts as used, as in Martello's staircase). Corner points of level z are the cells not
//     in E_z whose -x neighbour and -y neighbour are each in E_z or a wall. The candidates are the
//     cells that are a corner point of some level; the block is dropped onto the heightmap at a
//     candidate in each offered orientation (REFERENCE section 3). Choice among the feasible ones:
//     lowest resting z, then smaller x + y, then lower action index (first fit, bottom-up).
// EP  (extreme points, Crainic, Perboli & Tadei 2008): a list of 3D extreme points kept across steps,
//     starting with (0,0,0). Placing a block (x,y,z,dx,dy,dz) removes the points inside its column
//     [x,x+dx)x[y,y+dy)x[0,z+dz) and adds the six projections of its three outer corners:
//     (x+dx, y, z) along -y (at level z, up to the first column higher than z, or the wall) and
//     along -z (dropped onto the heightmap); (x, y+dy, z) along -x and along -z; (x, y, z+dz) along
//     -x and along -y (at level z+dz). Points outside the bin are dropped, duplicates merged. A block
//     is dropped onto the heightmap at a point's (x, y) in each offered orientation; among feasible
//     ones the "residual space" merit of Crainic et al. is minimised:
//     (RSx - w) + (RSy - l) + (Z - z - h), with RSx / RSy the free run from (x, y) along +x / +y at
//     the resting height z (cells with H <= z, up to the wall). Ties: lower z, smaller x + y, lower
//     action index.
// EMS (empty maximal spaces, Ha et al. 2017): a list of empty maximal spaces kept across steps,
//     starting with the whole bin. A placed block removes its column [x,x+dx)x[y,y+dy)x[0,z+dz) (the
//     heightmap loses voids under a block): every space it cuts is replaced by its up to five
//     remainders (left/right of it in x, in y, above it), and spaces inside another space are
//     removed. Choice (Ha et al.'s rule as the GREViT paper summarises it, read as "the block goes
//     into the largest empty space"): spaces are visited by decreasing volume (ties: lower z1,
//     smaller x1 + y1, smaller x1); the block goes at the min corner (x1, y1) of the first space
//     that holds it in some offered, feasible orientation (w, l, h within the space's extents). Among
//     that space's orientations, the one after which the largest empty maximal space (by volume) is
//     largest; ties: lower z, lower action index. (Scoring every space corner globally by the
//     largest remaining space was also tried; it packs better than HM, contrary to the paper.)
// CP, EP and EMS place only at their own candidates: when none of them is feasible they return
// kNoPlacement and the bin is closed, even if some other position would take the block (these
// methods are defined by their candidate sets; an earlier fallback to DBL made them DBL hybrids).
// HM and DBL consider every position, so they close the bin only when no action is feasible.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "bpp/policy.h"

namespace grevit::bpp {

class HeightmapMinimization : public PlacementPolicy {
 public:
  // pct: PCT's candidate range and tie order ("hm"); otherwise every position ("hm-full").
  explicit HeightmapMinimization(bool pct = true) : pct_(pct) {}
  std::string name() const override { return pct_ ? "hm" : "hm-full"; }
  int choose(const State& state, const Block& block, const uint8_t* mask) override;

 private:
  bool pct_;
};

class DeepestBottomLeft : public PlacementPolicy {
 public:
  explicit DeepestBottomLeft(bool pct = true) : pct_(pct) {}
  std::string name() const override { return pct_ ? "dbl" : "dbl-full"; }
  int choose(const State& state, const Block& block, const uint8_t* mask) override;

 private:
  bool pct_;
};

class CornerPoints : public PlacementPolicy {
 public:
  std::string name() const override { return "cp"; }
  int choose(const State& state, const Block& block, const uint8_t* mask) override;
};

class ExtremePoints : public PlacementPolicy {
 public:
  struct Point {
    int x, y, z;
    bool operator==(const Point&) const = default;
  };
  std::string name() const override { return "ep"; }
  void reset(const Bin& bin, int num_orientations) override;
  int choose(const State& state, const Block& block, const uint8_t* mask) override;
  void observe(const State& after, const Placement& placement) override;
  const std::vector<Point>& points() const { return points_; }

 private:
  std::vector<Point> points_{{0, 0, 0}};
};

class EmptyMaximalSpaces : public PlacementPolicy {
 public:
  struct Space {
    int x1, y1, z1, x2, y2, z2;  // half-open [x1,x2) x [y1,y2) x [z1,z2)
    long volume() const { return static_cast<long>(x2 - x1) * (y2 - y1) * (z2 - z1); }
    bool operator==(const Space&) const = default;
  };
  std::string name() const override { return "ems"; }
  void reset(const Bin& bin, int num_orientations) override;
  int choose(const State& state, const Block& block, const uint8_t* mask) override;
  void observe(const State& after, const Placement& placement) override;
  const std::vector<Space>& spaces() const { return spaces_; }

 private:
  std::vector<Space> spaces_;
  bool initialised_ = false;
};

// "cp" | "ep" | "ems" | "hm" | "dbl" | "hm-full" | "dbl-full". Throws InputError listing the valid names.
std::unique_ptr<PlacementPolicy> make_heuristic(const std::string& name);
const std::vector<std::string>& heuristic_names();

}  // namespace grevit::bpp
