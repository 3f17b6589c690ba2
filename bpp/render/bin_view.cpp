#include "bpp/render/bin_view.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <tuple>

namespace grevit::render {

namespace {

constexpr double kCos30 = 0.86602540378443865;

constexpr Rgb kFloor{232, 232, 232}, kWall{246, 246, 246}, kGrid{214, 214, 214}, kBackEdge{150, 150, 150};
constexpr Rgb kFrontEdge{110, 110, 110}, kBlockEdge{35, 35, 35}, kNextEdge{225, 25, 25}, kText{20, 20, 20};
constexpr Rgb kSubtleText{90, 90, 90};

Rgb mix(Rgb a, Rgb b, double t) {
  auto channel = [t](uint8_t u, uint8_t v) { return static_cast<uint8_t>(std::lround(u + (v - u) * t)); };
  return {channel(a.r, b.r), channel(a.g, b.g), channel(a.b, b.b)};
}

// The eight corners' coordinates of a box: min (x0, y0, z0), max (x1, y1, z1).
struct Box {
  double x0, y0, z0, x1, y1, z1;
  explicit Box(const bpp::Placement& p) : x0(p.x), y0(p.y), z0(p.z), x1(p.x + p.dx), y1(p.y + p.dy), z1(p.z + p.dz) {}
};

// Range of the screen functional a*x + b*y + c*z (a + b + c = 0, so it is constant along the view
// direction (1, 1, 1)) over a box.
std::pair<double, double> screen_range(const Box& b, int a, int bb, int c) {
  auto pick = [](int k, double lo, double hi) { return k > 0 ? std::make_pair(k * lo, k * hi) : std::make_pair(k * hi, k * lo); };
  const auto [xl, xh] = pick(a, b.x0, b.x1);
  const auto [yl, yh] = pick(bb, b.y0, b.y1);
  const auto [zl, zh] = pick(c, b.z0, b.z1);
  return {xl + yl + zl, xh + yh + zh};
}

// The projection of a box is the hexagon cut out by the ranges of x - y, x - z and y - z; two
// hexagons overlap (more than along an edge) iff all three ranges overlap.
bool pictures_overlap(const Box& a, const Box& b) {
  static constexpr int kFunctionals[3][3] = {{1, -1, 0}, {1, 0, -1}, {0, 1, -1}};
  for (const auto& f : kFunctionals) {
    const auto [alo, ahi] = screen_range(a, f[0], f[1], f[2]);
    const auto [blo, bhi] = screen_range(b, f[0], f[1], f[2]);
    if (!(alo < bhi && blo < ahi)) return false;
  }
  return true;
}

// a is on the far side of a plane that separates it from b (the viewer is at +x, +y, +z).
bool behind(const Box& a, const Box& b) { return a.x1 <= b.x0 || a.y1 <= b.y0 || a.z1 <= b.z0; }

void quad(Canvas& canvas, const IsoProjection& iso, const std::array<std::array<double, 3>, 4>& corners, Rgb fill) {
  std::vector<Point> pts;
  for (const auto& c : corners) pts.push_back(iso(c[0], c[1], c[2]));
  canvas.polygon(pts, fill);
}

void edge(Canvas& canvas, const IsoProjection& iso, std::array<double, 3> a, std::array<double, 3> b, Rgb colour,
          double width) {
  canvas.line(iso(a[0], a[1], a[2]), iso(b[0], b[1], b[2]), colour, width);
}

void draw_block(Canvas& canvas, const IsoProjection& iso, const Box& b, Rgb colour) {
  quad(canvas, iso, {{{b.x0, b.y0, b.z1}, {b.x1, b.y0, b.z1}, {b.x1, b.y1, b.z1}, {b.x0, b.y1, b.z1}}},
       face_colour(colour, Face::Top));
  quad(canvas, iso, {{{b.x1, b.y0, b.z0}, {b.x1, b.y1, b.z0}, {b.x1, b.y1, b.z1}, {b.x1, b.y0, b.z1}}},
       face_colour(colour, Face::PlusX));
  quad(canvas, iso, {{{b.x0, b.y1, b.z0}, {b.x1, b.y1, b.z0}, {b.x1, b.y1, b.z1}, {b.x0, b.y1, b.z1}}},
       face_colour(colour, Face::PlusY));
  // The nine visible edges: the top face's four, the three verticals in front, the two bottom ones.
  const double w = 1.0;
  edge(canvas, iso, {b.x0, b.y0, b.z1}, {b.x1, b.y0, b.z1}, kBlockEdge, w);
  edge(canvas, iso, {b.x1, b.y0, b.z1}, {b.x1, b.y1, b.z1}, kBlockEdge, w);
  edge(canvas, iso, {b.x1, b.y1, b.z1}, {b.x0, b.y1, b.z1}, kBlockEdge, w);
  edge(canvas, iso, {b.x0, b.y1, b.z1}, {b.x0, b.y0, b.z1}, kBlockEdge, w);
  edge(canvas, iso, {b.x1, b.y0, b.z0}, {b.x1, b.y0, b.z1}, kBlockEdge, w);
  edge(canvas, iso, {b.x1, b.y1, b.z0}, {b.x1, b.y1, b.z1}, kBlockEdge, w);
  edge(canvas, iso, {b.x0, b.y1, b.z0}, {b.x0, b.y1, b.z1}, kBlockEdge, w);
  edge(canvas, iso, {b.x1, b.y0, b.z0}, {b.x1, b.y1, b.z0}, kBlockEdge, w);
  edge(canvas, iso, {b.x1, b.y1, b.z0}, {b.x0, b.y1, b.z0}, kBlockEdge, w);
}

void draw_outline(Canvas& canvas, const IsoProjection& iso, const Box& b, Rgb colour, double width) {
  const double xs[2] = {b.x0, b.x1}, ys[2] = {b.y0, b.y1}, zs[2] = {b.z0, b.z1};
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 2; ++j) {
      edge(canvas, iso, {xs[0], ys[i], zs[j]}, {xs[1], ys[i], zs[j]}, colour, width);
      edge(canvas, iso, {xs[i], ys[0], zs[j]}, {xs[i], ys[1], zs[j]}, colour, width);
      edge(canvas, iso, {xs[i], ys[j], zs[0]}, {xs[i], ys[j], zs[1]}, colour, width);
    }
}

}  // namespace

Point IsoProjection::operator()(double x, double y, double z) const {
  return {origin_x + (x - y) * kCos30 * scale, origin_y + (x + y) * 0.5 * scale - z * scale};
}

IsoProjection fit_projection(const bpp::Bin& bin, double left, double top, double width, double height) {
  const double span = bin.X + bin.Y;
  const double s = std::min(width / (span * kCos30), height / (bin.Z + span / 2));
  IsoProjection p;
  p.scale = s;
  // Screen x runs from -Y*cos30*s (the corner x = 0, y = Y) to X*cos30*s; screen y from -Z*s (the
  // back top corner) to (X + Y)/2*s (the front bottom corner).
  p.origin_x = left + (width - span * kCos30 * s) / 2 + bin.Y * kCos30 * s;
  p.origin_y = top + (height - (bin.Z + span / 2) * s) / 2 + bin.Z * s;
  return p;
}

std::vector<size_t> painter_order(const std::vector<bpp::Placement>& boxes) {
  const size_t n = boxes.size();
  std::vector<Box> b;
  for (const auto& p : boxes) b.emplace_back(p);
  std::vector<std::vector<size_t>> later(n);  // later[i]: boxes to paint after i
  std::vector<int> waiting(n, 0);            // boxes still to paint before i
  for (size_t i = 0; i < n; ++i)
    for (size_t j = i + 1; j < n; ++j) {
      if (!pictures_overlap(b[i], b[j])) continue;
      if (behind(b[i], b[j])) {
        later[i].push_back(j);
        ++waiting[j];
      } else if (behind(b[j], b[i])) {
        later[j].push_back(i);
        ++waiting[i];
      }
    }
  auto depth = [&](size_t i) { return std::make_tuple(b[i].x0 + b[i].y0 + b[i].z0, i); };
  std::vector<size_t> order;
  std::vector<bool> done(n, false);
  while (order.size() < n) {
    // The ready box nearest the back corner; with none ready (a cycle), the nearest of all left.
    std::optional<size_t> pick, fallback;
    for (size_t i = 0; i < n; ++i) {
      if (done[i]) continue;
      if (!fallback || depth(i) < depth(*fallback)) fallback = i;
      if (waiting[i] == 0 && (!pick || depth(i) < depth(*pick))) pick = i;
    }
    const size_t next = pick ? *pick : *fallback;
    done[next] = true;
    order.push_back(next);
    for (size_t j : later[next]) --waiting[j];
  }
  return order;
}

Rgb step_colour(int step, int steps) {
  // Five stops of matplotlib's viridis.
  static constexpr Rgb kStops[5] = {{68, 1, 84}, {59, 82, 139}, {33, 145, 140}, {94, 201, 98}, {253, 231, 37}};
  const double t = steps > 1 ? std::clamp(static_cast<double>(step) / (steps - 1), 0.0, 1.0) : 0.5;
  const double u = t * 4;
  const int i = std::min(3, static_cast<int>(u));
  return mix(kStops[i], kStops[i + 1], u - i);
}

Rgb face_colour(Rgb block, Face face) {
  switch (face) {
    case Face::Top: return mix(block, Rgb{255, 255, 255}, 0.18);
    case Face::PlusY: return mix(block, Rgb{0, 0, 0}, 0.15);
    case Face::PlusX: return mix(block, Rgb{0, 0, 0}, 0.38);
  }
  return block;
}

PanelLayout panel_layout(const bpp::Bin& bin, double left, double top) {
  PanelLayout l;
  l.text_left = left + 14;
  l.text_top = top + 12;
  l.iso = fit_projection(bin, left + 10, top + 56, 420, kPanelHeight - 70);
  l.map_cell = std::floor(std::min(170.0 / bin.X, 170.0 / bin.Y));
  l.map_left = left + 452;
  l.map_top = top + 92;
  return l;
}

void draw_bin(Canvas& canvas, const BinPicture& pic, double left, double top) {
  const PanelLayout l = panel_layout(pic.bin, left, top);
  const IsoProjection& iso = l.iso;
  const double X = pic.bin.X, Y = pic.bin.Y, Z = pic.bin.Z;
  canvas.text({l.text_left, l.text_top}, pic.title, kText, 11);
  canvas.text({l.text_left, l.text_top + 19}, pic.caption, kSubtleText, 9);

  // The back of the bin: floor with its cell grid, the two back walls and their edges.
  quad(canvas, iso, {{{0, 0, 0}, {X, 0, 0}, {X, Y, 0}, {0, Y, 0}}}, kFloor);
  quad(canvas, iso, {{{0, 0, 0}, {0, Y, 0}, {0, Y, Z}, {0, 0, Z}}}, kWall);
  quad(canvas, iso, {{{0, 0, 0}, {X, 0, 0}, {X, 0, Z}, {0, 0, Z}}}, kWall);
  for (int i = 1; i < pic.bin.X; ++i) edge(canvas, iso, {double(i), 0, 0}, {double(i), Y, 0}, kGrid, 0.7);
  for (int j = 1; j < pic.bin.Y; ++j) edge(canvas, iso, {0, double(j), 0}, {X, double(j), 0}, kGrid, 0.7);
  edge(canvas, iso, {0, 0, 0}, {0, 0, Z}, kBackEdge, 1);
  edge(canvas, iso, {0, 0, 0}, {X, 0, 0}, kBackEdge, 1);
  edge(canvas, iso, {0, 0, 0}, {0, Y, 0}, kBackEdge, 1);
  edge(canvas, iso, {0, 0, Z}, {X, 0, Z}, kBackEdge, 1);
  edge(canvas, iso, {0, 0, Z}, {0, Y, Z}, kBackEdge, 1);
  edge(canvas, iso, {X, 0, 0}, {X, 0, Z}, kBackEdge, 1);
  edge(canvas, iso, {0, Y, 0}, {0, Y, Z}, kBackEdge, 1);

  for (size_t k : painter_order(pic.placed))
    draw_block(canvas, iso, Box(pic.placed[k]), step_colour(static_cast<int>(k), pic.colour_steps));

  // The front of the frame, over the blocks (as if the bin were glass).
  edge(canvas, iso, {X, 0, 0}, {X, Y, 0}, kFrontEdge, 1);
  edge(canvas, iso, {0, Y, 0}, {X, Y, 0}, kFrontEdge, 1);
  edge(canvas, iso, {X, Y, 0}, {X, Y, Z}, kFrontEdge, 1);
  edge(canvas, iso, {X, 0, Z}, {X, Y, Z}, kFrontEdge, 1);
  edge(canvas, iso, {0, Y, Z}, {X, Y, Z}, kFrontEdge, 1);
  if (pic.next) draw_outline(canvas, iso, Box(*pic.next), kNextEdge, 2);

  // The heightmap seen from above: cell (x, y) at column x, row y, darker where higher.
  const double c = l.map_cell;
  canvas.text({l.map_left, l.map_top - 36}, "heights, top view", kText, 8);
  canvas.text({l.map_left, l.map_top - 20}, "x ->  (y down)", kSubtleText, 7);
  for (int x = 0; x < pic.bin.X; ++x)
    for (int y = 0; y < pic.bin.Y; ++y) {
      const int h = pic.heights.height(x, y);
      const Rgb fill = mix(Rgb{250, 250, 250}, Rgb{60, 60, 60}, static_cast<double>(h) / pic.bin.Z);
      const double x0 = l.map_left + x * c, y0 = l.map_top + y * c;
      canvas.polygon({{x0, y0}, {x0 + c, y0}, {x0 + c, y0 + c}, {x0, y0 + c}}, fill);
      if (c >= 12) {
        const std::string label = std::to_string(h);
        const double size = std::floor(c * 0.4);
        canvas.text({x0 + (c - Canvas::text_width(label, size)) / 2, y0 + (c - size) / 2}, label,
                    h * 2 > pic.bin.Z ? Rgb{255, 255, 255} : kText, size);
      }
    }
  for (int i = 0; i <= pic.bin.X; ++i)
    canvas.line({l.map_left + i * c, l.map_top}, {l.map_left + i * c, l.map_top + Y * c}, kBackEdge, 0.6);
  for (int j = 0; j <= pic.bin.Y; ++j)
    canvas.line({l.map_left, l.map_top + j * c}, {l.map_left + X * c, l.map_top + j * c}, kBackEdge, 0.6);

  // The colour scale.
  const double bar_top = l.map_top + Y * c + 26, bar_width = X * c;
  canvas.text({l.map_left, bar_top - 14}, "arrival step", kText, 8);
  constexpr int kChunks = 24;
  for (int i = 0; i < kChunks; ++i) {
    const double x0 = l.map_left + bar_width * i / kChunks, x1 = l.map_left + bar_width * (i + 1) / kChunks;
    canvas.polygon({{x0, bar_top}, {x1 + 0.5, bar_top}, {x1 + 0.5, bar_top + 10}, {x0, bar_top + 10}},
                   step_colour(i, kChunks));
  }
  const std::string last = std::to_string(std::max(1, pic.colour_steps));
  canvas.text({l.map_left, bar_top + 15}, "1", kSubtleText, 7);
  canvas.text({l.map_left + bar_width - Canvas::text_width(last, 7), bar_top + 15}, last, kSubtleText, 7);
  if (pic.next) {
    canvas.line({l.map_left, bar_top + 38}, {l.map_left + 16, bar_top + 38}, kNextEdge, 2);
    canvas.text({l.map_left + 22, bar_top + 34}, "next placement", kText, 7);
  }
}

FigureSize figure_size(size_t pictures, int columns) {
  const size_t cols = std::max<size_t>(1, std::min<size_t>(static_cast<size_t>(columns), pictures));
  const size_t rows = (pictures + cols - 1) / cols;
  return {static_cast<int>(cols) * kPanelWidth, static_cast<int>(std::max<size_t>(1, rows)) * kPanelHeight};
}

void draw_figure(Canvas& canvas, const std::vector<BinPicture>& pictures, int columns) {
  const size_t cols = std::max<size_t>(1, std::min<size_t>(static_cast<size_t>(columns), pictures.size()));
  for (size_t i = 0; i < pictures.size(); ++i)
    draw_bin(canvas, pictures[i], static_cast<double>(i % cols) * kPanelWidth, static_cast<double>(i / cols) * kPanelHeight);
}

}  // namespace grevit::render
