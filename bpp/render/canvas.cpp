#include "bpp/render/canvas.h"

#include <stb_easy_font.h>
#include <stb_image_write.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cerrno>
#include <cstring>
#include <filesystem>

#include <fcntl.h>
#include <unistd.h>

#include "bpp/error.h"

namespace grevit::render {

namespace {

// stb_easy_font draws capitals 7 units high; its glyph table covers ASCII 32..126 only.
constexpr double kFontCapHeight = 7.0;

std::string printable(const std::string& text) {
  std::string out = text;
  for (char& c : out)
    if (c < 32 || c > 126) c = '?';
  return out;
}

std::string hex(Rgb c) {
  char buf[8];
  std::snprintf(buf, sizeof buf, "#%02x%02x%02x", c.r, c.g, c.b);
  return buf;
}

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f", v);
  return buf;
}

std::string xml_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '&': out += "&amp;"; break;
      case '"': out += "&quot;"; break;
      default: out += c;
    }
  }
  return out;
}

// The four corners of a line of `width` from a to b (a thin rectangle).
std::vector<Point> line_quad(Point a, Point b, double width) {
  const double dx = b.x - a.x, dy = b.y - a.y, len = std::hypot(dx, dy);
  if (len == 0) return {};
  const double nx = -dy / len * width / 2, ny = dx / len * width / 2;
  return {{a.x + nx, a.y + ny}, {b.x + nx, b.y + ny}, {b.x - nx, b.y - ny}, {a.x - nx, a.y - ny}};
}

}  // namespace

double Canvas::text_width(const std::string& text, double size) {
  std::string s = printable(text);
  return stb_easy_font_width(s.data()) * size / kFontCapHeight;
}

RasterCanvas::RasterCanvas(int width, int height, Rgb background, int supersample)
    : Canvas(width, height), ss_(supersample), fine_width_(width * supersample), fine_height_(height * supersample) {
  fine_.resize(static_cast<size_t>(fine_width_) * static_cast<size_t>(fine_height_) * 3);
  for (size_t i = 0; i < fine_.size(); i += 3) {
    fine_[i] = background.r;
    fine_[i + 1] = background.g;
    fine_[i + 2] = background.b;
  }
}

void RasterCanvas::polygon(const std::vector<Point>& points, Rgb fill) {
  if (points.size() < 3) return;
  double top = points[0].y, bottom = points[0].y;
  for (const auto& p : points) {
    top = std::min(top, p.y);
    bottom = std::max(bottom, p.y);
  }
  const int row_begin = std::max(0, static_cast<int>(std::floor(top * ss_)));
  const int row_end = std::min(fine_height_ - 1, static_cast<int>(std::ceil(bottom * ss_)));
  std::vector<double> crossings;
  for (int row = row_begin; row <= row_end; ++row) {
    // Sample at the centre of each fine pixel: in canvas units, y = (row + 0.5) / ss.
    const double y = (row + 0.5) / ss_;
    crossings.clear();
    for (size_t i = 0; i < points.size(); ++i) {
      const Point& a = points[i];
      const Point& b = points[(i + 1) % points.size()];
      if ((a.y <= y && y < b.y) || (b.y <= y && y < a.y)) crossings.push_back(a.x + (y - a.y) / (b.y - a.y) * (b.x - a.x));
    }
    std::sort(crossings.begin(), crossings.end());
    for (size_t i = 0; i + 1 < crossings.size(); i += 2) {
      // Fine pixel columns whose centres (col + 0.5) / ss lie in [left, right).
      const int col_begin = std::max(0, static_cast<int>(std::ceil(crossings[i] * ss_ - 0.5)));
      const int col_end = std::min(fine_width_, static_cast<int>(std::ceil(crossings[i + 1] * ss_ - 0.5)));
      for (int col = col_begin; col < col_end; ++col) {
        const size_t k = (static_cast<size_t>(row) * static_cast<size_t>(fine_width_) + static_cast<size_t>(col)) * 3;
        fine_[k] = fill.r;
        fine_[k + 1] = fill.g;
        fine_[k + 2] = fill.b;
      }
    }
  }
}

void RasterCanvas::line(Point a, Point b, Rgb colour, double width) { polygon(line_quad(a, b, width), colour); }

void RasterCanvas::text(Point top_left, const std::string& text, Rgb colour, double size) {
  std::string s = printable(text);
  // About 270 bytes of vertices per character (stb_easy_font's own estimate); 64 bytes per quad.
  std::vector<char> vertices(s.size() * 400 + 64);
  const int quads = stb_easy_font_print(0, 0, s.data(), nullptr, vertices.data(), static_cast<int>(vertices.size()));
  const double scale = size / kFontCapHeight;
  for (int q = 0; q < quads; ++q) {
    std::vector<Point> corners;
    for (int v = 0; v < 4; ++v) {
      float xy[2];
      std::memcpy(xy, vertices.data() + (q * 4 + v) * 16, sizeof xy);  // vertex = x, y, z, colour
      corners.push_back({top_left.x + xy[0] * scale, top_left.y + xy[1] * scale});
    }
    polygon(corners, colour);
  }
}

Image RasterCanvas::image() const {
  Image out;
  out.width = width_;
  out.height = height_;
  out.rgb.resize(static_cast<size_t>(width_) * static_cast<size_t>(height_) * 3);
  const int n = ss_ * ss_;
  for (int y = 0; y < height_; ++y)
    for (int x = 0; x < width_; ++x)
      for (int c = 0; c < 3; ++c) {
        int sum = 0;
        for (int fy = 0; fy < ss_; ++fy)
          for (int fx = 0; fx < ss_; ++fx)
            sum += fine_[(static_cast<size_t>(y * ss_ + fy) * static_cast<size_t>(fine_width_) +
                          static_cast<size_t>(x * ss_ + fx)) * 3 + static_cast<size_t>(c)];
        out.rgb[(static_cast<size_t>(y) * static_cast<size_t>(width_) + static_cast<size_t>(x)) * 3 +
                static_cast<size_t>(c)] = static_cast<uint8_t>((sum + n / 2) / n);
      }
  return out;
}

SvgCanvas::SvgCanvas(int width, int height, Rgb background) : Canvas(width, height) {
  body_ << "<rect width=\"" << width << "\" height=\"" << height << "\" fill=\"" << hex(background) << "\"/>\n";
}

void SvgCanvas::polygon(const std::vector<Point>& points, Rgb fill) {
  if (points.size() < 3) return;
  body_ << "<polygon points=\"";
  for (size_t i = 0; i < points.size(); ++i) body_ << (i ? " " : "") << num(points[i].x) << ',' << num(points[i].y);
  // A hairline stroke of the fill colour closes the seams the antialiasing leaves between faces.
  body_ << "\" fill=\"" << hex(fill) << "\" stroke=\"" << hex(fill) << "\" stroke-width=\"0.5\"/>\n";
}

void SvgCanvas::line(Point a, Point b, Rgb colour, double width) {
  body_ << "<line x1=\"" << num(a.x) << "\" y1=\"" << num(a.y) << "\" x2=\"" << num(b.x) << "\" y2=\"" << num(b.y)
        << "\" stroke=\"" << hex(colour) << "\" stroke-width=\"" << num(width) << "\" stroke-linecap=\"round\"/>\n";
}

void SvgCanvas::text(Point top_left, const std::string& text, Rgb colour, double size) {
  // A monospace capital is about 0.7 of the font size.
  body_ << "<text x=\"" << num(top_left.x) << "\" y=\"" << num(top_left.y + size) << "\" font-family=\"monospace\" xml:space=\"preserve\" font-size=\""
        << num(size / 0.7) << "\" fill=\"" << hex(colour) << "\">" << xml_escape(printable(text)) << "</text>\n";
}

std::string SvgCanvas::document() const {
  std::ostringstream out;
  out << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << width_
      << "\" height=\"" << height_ << "\" viewBox=\"0 0 " << width_ << ' ' << height_ << "\">\n"
      << body_.str() << "</svg>\n";
  return out.str();
}

namespace {

// Writes `size` bytes to `path` so that it holds the old file or the whole new one, never a part:
// a temporary file in the same folder, every write, the fsync and the close checked, then renamed
// onto path. A full disk or a file-size limit leaves the old file (or none) and throws.
void write_whole_file(const std::string& path, const void* data, size_t size, const std::string& what) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::path target = path;  // through a symbolic link to the file it names, as writing in place did
  if (fs::is_symlink(fs::symlink_status(target, ec))) {
    const fs::path resolved = fs::weakly_canonical(target, ec);
    if (!ec) target = resolved;
  }
  const fs::path folder = target.has_parent_path() ? target.parent_path() : fs::path(".");
  auto error = [&](const std::string& step, int err) {
    return bpp::InputError(path + ": cannot write the " + what + " (" + step + ": " + std::strerror(err) + ")");
  };
  std::string tmp;
  int fd = -1;
  for (int n = 0; fd < 0 && n < 100; ++n) {  // a name no other writer holds
    std::string name(1, '.');  // appended piece by piece: g++ 12 warns falsely (-Wrestrict) on a + chain
    name += target.filename().string();
    name += ".tmp-";
    name += std::to_string(::getpid());
    name += '-';
    name += std::to_string(n);
    tmp = (folder / name).string();
    fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (fd < 0 && errno != EEXIST) throw error("creating " + tmp, errno);
  }
  if (fd < 0) throw error("creating " + tmp, EEXIST);
  auto give_up = [&](const std::string& step) {
    const int err = errno;
    if (fd >= 0) ::close(fd);
    ::unlink(tmp.c_str());
    throw error(step, err);
  };
  const char* p = static_cast<const char*>(data);
  for (size_t left = size; left > 0;) {
    const ssize_t n = ::write(fd, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) give_up("writing " + tmp);
    p += n;
    left -= static_cast<size_t>(n);
  }
  if (::fsync(fd) != 0) give_up("flushing " + tmp);
  const int closed = ::close(fd);
  fd = -1;
  if (closed != 0) give_up("closing " + tmp);
  if (::rename(tmp.c_str(), target.c_str()) != 0) give_up("renaming " + tmp);
}

}  // namespace

int64_t raster_bytes(int width, int height, int supersample) {
  const int64_t pixels = int64_t{width} * height;
  // The supersampled canvas, the averaged image and the PNG (at most about its raw size).
  return pixels * 3 * (int64_t{supersample} * supersample + 2);
}

void write_png(const std::string& path, const Image& image) {
  std::string png;
  auto append = [](void* context, void* data, int size) {
    static_cast<std::string*>(context)->append(static_cast<const char*>(data), static_cast<size_t>(size));
  };
  if (!stbi_write_png_to_func(append, &png, image.width, image.height, 3, image.rgb.data(), image.width * 3))
    throw bpp::InputError(path + ": cannot encode the PNG image");
  write_whole_file(path, png.data(), png.size(), "PNG file");
}

void write_text_file(const std::string& path, const std::string& text) {
  write_whole_file(path, text.data(), text.size(), "file");
}

}  // namespace grevit::render
