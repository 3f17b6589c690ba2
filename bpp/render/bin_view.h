// Pictures of packed bins: an isometric view of the blocks (painter's algorithm over box faces),
// the bin's frame, the heightmap as a small top view, and a caption; several bins as a grid.
//
// The view looks at the bin from the (+x, +y, +z) side: the corner x = y = 0 is at the back, x runs
// down to the right, y down to the left, z up. Of each block the top (+z), the +x face (right) and
// the +y face (left) are visible; they are shaded light, dark and middle. A block's colour gives its
// arrival step (dark violet first, yellow last).
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "bpp/environment.h"
#include "bpp/render/canvas.h"

namespace grevit::render {

struct IsoProjection {
  double origin_x = 0, origin_y = 0;  // where the bin point (0, 0, 0) lands on the canvas
  double scale = 1;                   // pixels per cell along z
  Point operator()(double x, double y, double z) const;
};

// The largest projection of the whole bin (frame included) that fits the rectangle, centred in it.
IsoProjection fit_projection(const bpp::Bin& bin, double left, double top, double width, double height);

// An order in which to paint non-overlapping boxes so that each box is painted after every box it
// may hide: b must follow a when their pictures overlap and a lies on the far side of a plane that
// separates them. For boxes in a bin this relation has no cycles in practice; if it had one, the box
// nearest the back corner among those left is painted first.
std::vector<size_t> painter_order(const std::vector<bpp::Placement>& boxes);

// Colour of arrival step `step` of `steps` (viridis, dark violet to yellow).
Rgb step_colour(int step, int steps);
enum class Face { Top, PlusY, PlusX };
Rgb face_colour(Rgb block, Face face);

struct BinPicture {
  bpp::Bin bin;
  std::vector<bpp::Placement> placed;  // in arrival order; block k gets step_colour(k, colour_steps)
  std::optional<bpp::Placement> next;  // the placement that comes next, drawn as a red outline
  int colour_steps = 1;                // placements of the whole episode, so colours do not change with --step
  bpp::State heights;                  // the heightmap after `placed`
  std::string title;                   // first caption line, e.g. "sequence 3  hm"
  std::string caption;                 // second line, e.g. "ratio 0.612, 41 of 57 blocks placed"
};

// One picture is a panel of kPanelWidth x kPanelHeight pixels.
constexpr int kPanelWidth = 640;
constexpr int kPanelHeight = 470;

struct PanelLayout {
  IsoProjection iso;                    // the 3D view
  double map_left = 0, map_top = 0;     // the heightmap's top-left corner: cell (x, y) is the square at
  double map_cell = 0;                  // (map_left + x * map_cell, map_top + y * map_cell)
  double text_left = 0, text_top = 0;   // the caption
};
PanelLayout panel_layout(const bpp::Bin& bin, double left, double top);

void draw_bin(Canvas& canvas, const BinPicture& picture, double left, double top);

// A grid of pictures, `columns` per row, in the order given.
struct FigureSize {
  int width = 0, height = 0;
};
FigureSize figure_size(size_t pictures, int columns);
void draw_figure(Canvas& canvas, const std::vector<BinPicture>& pictures, int columns);

// Background of the pictures (the tests look for pixels that differ from it).
constexpr Rgb kBackground{255, 255, 255};

}  // namespace grevit::render
