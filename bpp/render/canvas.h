// A drawing surface with three primitives (filled polygon, line, text) and two back ends: a raster
// image written as PNG (through stb_image_write, Debian libstb-dev) and an SVG document. The bin
// pictures (bin_view.h) are drawn once against Canvas, so the PNG and the SVG show the same thing.
//
// Coordinates are pixels, x to the right, y downwards, (0, 0) the top-left corner.
#pragma once

#include <cstdint>
#include <sstream>
#include <string>
#include <vector>

namespace grevit::render {

struct Rgb {
  uint8_t r = 0, g = 0, b = 0;
  bool operator==(const Rgb&) const = default;
};

struct Point {
  double x = 0, y = 0;
};

class Canvas {
 public:
  Canvas(int width, int height) : width_(width), height_(height) {}
  virtual ~Canvas() = default;
  int width() const { return width_; }
  int height() const { return height_; }

  // Fills a simple polygon (even-odd rule).
  virtual void polygon(const std::vector<Point>& points, Rgb fill) = 0;
  virtual void line(Point a, Point b, Rgb colour, double width) = 0;
  // One line of ASCII text (other bytes are drawn as '?') with its top-left corner at `top_left`;
  // `size` is the height of a capital letter in pixels.
  virtual void text(Point top_left, const std::string& text, Rgb colour, double size) = 0;
  // Width in pixels of `text` at `size` (the raster font's; the SVG font is close to it).
  static double text_width(const std::string& text, double size);

 protected:
  int width_, height_;
};

// An RGB image, row-major, 3 bytes per pixel.
struct Image {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;
  Rgb at(int x, int y) const {
    const size_t i = (static_cast<size_t>(y) * static_cast<size_t>(width) + static_cast<size_t>(x)) * 3;
    return {rgb[i], rgb[i + 1], rgb[i + 2]};
  }
};

// Draws at `supersample` times the resolution and averages each supersample x supersample square
// into one pixel of image(): plain scanline filling, antialiased by the averaging.
class RasterCanvas : public Canvas {
 public:
  RasterCanvas(int width, int height, Rgb background, int supersample = 3);
  void polygon(const std::vector<Point>& points, Rgb fill) override;
  void line(Point a, Point b, Rgb colour, double width) override;
  void text(Point top_left, const std::string& text, Rgb colour, double size) override;
  Image image() const;

 private:
  int ss_;
  int fine_width_, fine_height_;
  std::vector<uint8_t> fine_;  // the supersampled pixels, RGB
};

class SvgCanvas : public Canvas {
 public:
  SvgCanvas(int width, int height, Rgb background);
  void polygon(const std::vector<Point>& points, Rgb fill) override;
  void line(Point a, Point b, Rgb colour, double width) override;
  void text(Point top_left, const std::string& text, Rgb colour, double size) override;
  std::string document() const;  // the complete SVG file

 private:
  std::ostringstream body_;
};

// The bytes a RasterCanvas of this size and what write_png makes of it take at once.
int64_t raster_bytes(int width, int height, int supersample = 3);
// Write `image` as a PNG file, `text` as a file: whole or not at all (a temporary file in the same
// folder, renamed onto `path` once every byte is on disk). Throw bpp::InputError naming the path
// and the reason when it cannot be written (a full disk, a file-size limit); the old file stays.
void write_png(const std::string& path, const Image& image);
void write_text_file(const std::string& path, const std::string& text);

}  // namespace grevit::render
