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
#include <string>

#include "bpp/environment.h"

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
std::array<int, 3> box_cells(const std::array<double, 3>& box_mm, double r, const std::string& field);

// A position or extent in cells, in millimetres.
inline double cells_to_mm(int cells, double r) { return cells * r; }

// "1200x800x1500 mm"
std::string mm_text(const std::array<double, 3>& mm);

}  // namespace grevit::cli
