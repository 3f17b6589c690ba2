// Millimetres at the edges: a bin and boxes measured in millimetres, played on a grid of
// `resolution_mm` millimetres per cell (`grevit serve`, Python, and the CLI's --resolution-mm
// share these, so one size gives one grid and one message everywhere; docs/millimetres.md).
//
// The bin becomes floor(side / R) cells per side: the grid lies inside the real bin, never over
// it. A box becomes ceil(side / R) cells per side: the cells it is given hold it, so a placement
// that is valid in cells (no overlap, inside the bin, supported as the rule asks) is valid in
// millimetres too, each box at its cell corner (cell index * R) with its slack on the far side.
// A quotient within 1e-9 (relative) of a whole number counts as that number, so 300 mm at
// 0.1 mm per cell is 3000 cells, not 2999 (300 / 0.1 is 2999.9999999999995 in doubles); the
// difference is far below any real measurement.
#pragma once

#include <array>
#include <iosfwd>
#include <string>

#include "bpp/environment.h"
#include "bpp/placements_file.h"
#include "bpp/sequences.h"
#include "flags.h"

namespace grevit::cli {

// The finest and coarsest grids accepted (millimetres per cell).
constexpr double kMinResolutionMm = 1e-3;
constexpr double kMaxResolutionMm = 1e6;

// Throws bpp::InputError naming `field` unless r is a finite number in
// [kMinResolutionMm, kMaxResolutionMm].
void check_resolution_mm(double r, const std::string& field);

// The bin's cells: floor(side / r) per side. Throws bpp::InputError naming the field (`field`[i])
// when a side is not a positive finite number, holds no whole cell, or gives more cells than the
// environment's limits (kMaxBinSide for x and y, kMaxBinHeight for z), saying which limit and the
// finest resolution at which that side would fit.
bpp::Bin bin_cells(const std::array<double, 3>& bin_mm, double r, const std::string& field);

// A box's cells: ceil(side / r) per side. Throws bpp::InputError naming `field`[i] when a side is
// not a positive finite number or needs more than kMaxBlockSide cells.
// One side of it; `field` names it.
int side_cells(double side_mm, double r, const std::string& field);
std::array<int, 3> box_cells(const std::array<double, 3>& box_mm, double r, const std::string& field);

// A position or extent in cells, in millimetres.
inline double cells_to_mm(int cells, double r) { return cells * r; }

// "1200x800x1500 mm"
std::string mm_text(const std::array<double, 3>& mm);

// "X,Y,Z" in millimetres (decimals allowed) -> the bin's cells; `field` ("--bin") names it in
// messages. Throws bpp::InputError.
bpp::Bin parse_bin_mm(const std::string& text, double r, const std::string& field);

// A sequence file whose sides are millimetres (decimals allowed; the density column as in cells),
// read as cells: every side rounded up (box_cells), then every check of bpp::read_sequences on
// the cells (each block must fit `bin`). Errors name the file and line.
bpp::SequenceSet read_sequences_mm(std::istream& in, const std::string& source, double r, const bpp::Bin& bin);
bpp::SequenceSet read_sequences_mm_file(const std::string& path, double r, const bpp::Bin& bin);

// A placements file in millimetres (what `grevit eval --placements` writes with
// --resolution-mm): every coordinate and extent must be a whole number of cells (within 1e-6 of
// one), then every check of bpp::read_placements. Errors name the file and line.
bpp::PlacementSet read_placements_mm(std::istream& in, const std::string& source, double r);
bpp::PlacementSet read_placements_mm_file(const std::string& path, double r);

// A cell coordinate as a placements file in millimetres writes it: the shortest text that reads
// back to cells * r.
std::string mm_field(int cells, double r);

// The CLI's --resolution-mm (eval, render, view), and the grid its flags describe: --bin in
// cells, or with --resolution-mm in millimetres (then converted), under --stability.
FlagSpec resolution_mm_flag_spec();
struct Grid {
  bpp::Bin bin;              // in cells
  double resolution_mm = 0;  // 0: --bin and the files are in cells
  bool millimetres() const { return resolution_mm > 0; }
};
// Throws UsageError naming --bin or --resolution-mm and the limit.
Grid grid_flags(const Flags& flags);
// A sequence or placements file in the grid's unit, as cells.
bpp::SequenceSet read_sequences_of(const Grid& grid, const std::string& path);
bpp::PlacementSet read_placements_of(const Grid& grid, const std::string& path);

}  // namespace grevit::cli
