// Stability rules: which resting placements a bin accepts (docs/stability.md).
//
// * zhao — Zhao et al. (AAAI 2021), the GREViT paper's rule: the share s of footprint cells at the
//   resting height and the number k of corner cells there decide (environment.h). Needs the
//   heightmap only.
// * pct  — PCT's "stacking tree" (Zhao et al., ICLR 2022; space.py of its released code). A block on
//   the floor is stable. Otherwise its supports are the placed boxes whose top is its resting height
//   and whose footprint overlaps its own; the corners of the contact rectangles span a convex hull,
//   shrunk by 10% toward the mean of its vertices, and the block's centre of mass (with the mass
//   stacked on it) must lie strictly inside. The block's mass is then handed down to its supports
//   (one support: all of it; the centre strictly inside one contact rectangle: all to that one;
//   two: the lever rule between the contact centres; more: least squares over PCT's pairwise
//   equations, shares summing to one), each support's centre of mass moves with the new load and
//   must pass the same test, recursively down to the floor. So a placement can be refused because a
//   box lower down would tip. Mass = volume x density (Block::density).
//   Two readings of PCT's code are kept exactly (docs/stability.md says why): a placement is tested along each
//   chain of supports separately — a box reached through a chain sees the new loads of that chain's
//   boxes and the committed loads of every other box above it (PCT's drop_box_virtual); and the
//   lever equations of three or more supports carry PCT's signs. Once placed, every box's load is the
//   consistent sum of what rests on it (PCT's drop_box).
// * none — any placement inside the bin that fits under its height (PCT's setting 2).
//
// Only the pct rule needs more than the heightmap: a StackingTree, kept incrementally in the State
// (a placement updates the loads of the boxes under it; a test changes nothing).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace grevit::bpp {

enum class Stability : uint8_t { Zhao, Pct, None };

// "zhao" | "pct" | "none". Throws InputError naming the text and the valid names.
Stability parse_stability(const std::string& name);
std::string stability_name(Stability rule);

// The boxes of a bin under the pct rule, their contacts and the loads they carry.
class StackingTree {
 public:
  StackingTree() = default;
  explicit StackingTree(int cells) : top_(static_cast<size_t>(cells), 0) {}

  // Whether a box of extents (w, l, h) and `density` resting at z with min corner (x, y) passes the
  // rule; `heights` is the bin's heightmap (Y columns per row), which it must agree with.
  bool stable(const uint8_t* heights, int Y, int w, int l, int h, int z, int x, int y, double density) const;
  // Records the box as placed (the caller has checked it) and hands its load down.
  void place(const uint8_t* heights, int Y, int w, int l, int h, int z, int x, int y, double density);
  // Clears every box (a new episode).
  void clear();

  int num_boxes() const { return static_cast<int>(boxes_.size()); }
  // Total mass resting on box i (its own included) and its centre of mass in the floor plane.
  double stack_mass(int i) const { return boxes_[static_cast<size_t>(i)].stack_mass; }
  double stack_centre_x(int i) const;
  double stack_centre_y(int i) const;
  bool operator==(const StackingTree&) const = default;

  struct Contact {
    int support = 0;         // index of the box below
    int x1, y1, x2, y2;      // the overlap rectangle (cells, [x1, x2) x [y1, y2))
    double mass = 0;         // the load this contact hands down, at (load_x, load_y)
    double load_x = 0, load_y = 0;
    bool operator==(const Contact&) const = default;
  };
  struct Box {
    int x, y, z, w, l, h;
    double mass;                        // own: volume x density
    double stack_mass;                  // own + every load resting on it
    double moment_x, moment_y;          // sum of mass x centre over own + loads
    int contact_begin, contact_end;     // its contacts in contacts_ (none on the floor)
    int hull_begin, hull_end;           // its shrunk support hull in hull_ (counter-clockwise)
    bool operator==(const Box&) const = default;
  };
  struct Point {
    double x, y;
    bool operator==(const Point&) const = default;
  };

 
  // One box of a chain of supports under test: its contacts and the loads it would hand down.
  struct ChainLink {
    int box;  // -1: the box being tested
    const Contact* contacts;
    int n;
    std::vector<double> mass, load_x, load_y;
  };

 private:
  [[noreturn]] static void throw_without_tree();
  bool supports_hold(std::vector<ChainLink>& chain) const;
  // The contacts of a box at (x, y, z) of footprint w x l: one per box whose top is z under it.
  void find_contacts(const uint8_t* heights, int Y, int w, int l, int z, int x, int y, std::vector<Contact>& out) const;

  std::vector<Box> boxes_;
  std::vector<Contact> contacts_;
  std::vector<Point> hull_;
  std::vector<uint16_t> top_;  // per cell: 1 + index of the box whose top is the cell's height, 0 = floor
};

namespace stability_detail {
// The shrunk support hull of contact rectangles (counter-clockwise vertices), and the test that a
// point lies strictly inside a counter-clockwise convex polygon. Exposed for the tests.
std::vector<StackingTree::Point> shrunk_hull(const std::vector<StackingTree::Contact>& contacts);
bool strictly_inside(const StackingTree::Point* hull, int n, double px, double py);
// The shares of a load of centre (cx, cy) handed to each contact, PCT's arithmetic (the header).
void load_shares(const StackingTree::Contact* contacts, int n, double cx, double cy, double* shares,
                 bool* at_contact_centre);
}  // namespace stability_detail

}  // namespace grevit::bpp
