#include "millimetres.h"

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <vector>

#include "bpp/error.h"
#include "bpp/sequences.h"

namespace grevit::cli {

namespace {

// side / r, snapped to a whole number when within 1e-9 (relative) of it.
double quotient(double side, double r) {
  const double q = side / r;
  const double whole = std::round(q);
  return std::abs(q - whole) <= 1e-9 * std::max(1.0, std::abs(q)) ? whole : q;
}

std::string number(double v) {
  std::ostringstream s;
  s.precision(10);
  s << v;
  return s.str();
}

std::string at(const std::string& field, size_t i) { return field + "[" + std::to_string(i) + "]"; }

void check_side(double side, const std::string& where) {
  if (!std::isfinite(side) || !(side > 0))
    throw bpp::InputError("'" + where + "' " + number(side) + ": expected a positive number of millimetres");
}

}  // namespace

void check_resolution_mm(double r, const std::string& field) {
  if (!std::isfinite(r) || !(r >= kMinResolutionMm) || !(r <= kMaxResolutionMm))
    throw bpp::InputError("'" + field + "' " + number(r) + ": expected a positive number of millimetres per cell in " +
                          number(kMinResolutionMm) + ".." + number(kMaxResolutionMm));
}

bpp::Bin bin_cells(const std::array<double, 3>& bin_mm, double r, const std::string& field) {
  int cells[3];
  const int limit[3] = {bpp::kMaxBinSide, bpp::kMaxBinSide, bpp::kMaxBinHeight};
  const char* limit_name[3] = {"kMaxBinSide, cells per floor side", "kMaxBinSide, cells per floor side",
                               "kMaxBinHeight, cells of height"};
  for (size_t i = 0; i < 3; ++i) {
    check_side(bin_mm[i], at(field, i));
    const double q = std::floor(quotient(bin_mm[i], r));
    if (q < 1)
      throw bpp::InputError("'" + at(field, i) + "' " + number(bin_mm[i]) + " mm holds no whole cell of " + number(r) +
                            " mm (resolution_mm): use a finer resolution or a larger bin");
    if (q > limit[i])
      throw bpp::InputError("'" + at(field, i) + "' " + number(bin_mm[i]) + " mm at " + number(r) + " mm per cell is " +
                            number(q) + " cells, above the limit of " + std::to_string(limit[i]) + " (" +
                            limit_name[i] + "): use a coarser grid, at least " + number(bin_mm[i] / limit[i]) +
                            " mm per cell");
    cells[i] = static_cast<int>(q);
  }
  return bpp::Bin{cells[0], cells[1], cells[2]};
}

int side_cells(double side_mm, double r, const std::string& field) {
  check_side(side_mm, field);
  const double q = std::ceil(quotient(side_mm, r));
  if (q > bpp::kMaxBlockSide)
    throw bpp::InputError("'" + field + "' " + number(side_mm) + " mm at " + number(r) + " mm per cell is " + number(q) +
                          " cells, more than any bin holds (" + std::to_string(bpp::kMaxBlockSide) + ")");
  return static_cast<int>(q);
}

std::array<int, 3> box_cells(const std::array<double, 3>& box_mm, double r, const std::string& field) {
  std::array<int, 3> cells{};
  for (size_t i = 0; i < 3; ++i) cells[i] = side_cells(box_mm[i], r, at(field, i));
  return cells;
}

std::string mm_text(const std::array<double, 3>& mm) {
  return number(mm[0]) + "x" + number(mm[1]) + "x" + number(mm[2]) + " mm";
}

bpp::Bin parse_bin_mm(const std::string& text, double r, const std::string& field) {
  std::array<double, 3> mm{};
  size_t pos = 0;
  for (size_t i = 0; i < 3; ++i) {
    const size_t comma = text.find(',', pos);
    const std::string part = text.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
    char* end = nullptr;
    mm[i] = std::strtod(part.c_str(), &end);
    if (part.empty() || *end != '\0' || (i < 2) != (comma != std::string::npos))
      throw bpp::InputError("'" + field + "' '" + text.substr(0, 80) +
                            "': expected X,Y,Z, three positive numbers of millimetres");
    pos = comma + 1;
  }
  return bin_cells(mm, r, field);
}

namespace {

std::vector<std::string> split_commas(const std::string& line) {
  std::vector<std::string> fields;
  size_t pos = 0;
  while (true) {
    const size_t c = line.find(',', pos);
    fields.push_back(line.substr(pos, c == std::string::npos ? std::string::npos : c - pos));
    if (c == std::string::npos) return fields;
    pos = c + 1;
  }
}

// A field of a millimetre file as a number; `where` names the file, line and column.
double mm_number(const std::string& text, const std::string& where) {
  char* end = nullptr;
  const double v = std::strtod(text.c_str(), &end);
  if (text.empty() || *end != '\0' || !std::isfinite(v))
    throw bpp::InputError(where + " '" + text.substr(0, 40) + "': expected a number of millimetres");
  return v;
}

// Rewrites a millimetre CSV line by line into its cells (the header and blank lines kept, so the
// line numbers of the cells' parser are the file's), `convert` turning one row's fields.
template <class Convert>
std::string to_cells_text(std::istream& in, const std::string& source, Convert convert) {
  std::ostringstream out;
  std::string line;
  long line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line_no == 1 || line.empty()) {
      out << line << '\n';
      continue;
    }
    std::vector<std::string> fields = split_commas(line);
    convert(fields, source + ":" + std::to_string(line_no));
    for (size_t i = 0; i < fields.size(); ++i) out << (i ? "," : "") << fields[i];
    out << '\n';
  }
  if (in.bad()) throw bpp::InputError(source + ": read error");
  return out.str();
}

std::ifstream open_file(const std::string& path, const std::string& what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw bpp::InputError(path + ": cannot open the " + what + " file");
  return in;
}

}  // namespace

bpp::SequenceSet read_sequences_mm(std::istream& in, const std::string& source, double r, const bpp::Bin& bin) {
  const char* axes[3] = {"x", "y", "z"};
  const std::string cells = to_cells_text(in, source, [&](std::vector<std::string>& f, const std::string& where) {
    if (f.size() < 4) return;  // the cells' parser says what is missing
    for (size_t i = 0; i < 3; ++i) {
      const double mm = mm_number(f[i + 1], where + ": " + axes[i]);
      try {
        f[i + 1] = std::to_string(side_cells(mm, r, axes[i]));
      } catch (const bpp::InputError& e) {
        throw bpp::InputError(where + ": " + e.what());
      }
    }
  });
  std::istringstream cells_in(cells);
  try {
    return bpp::read_sequences(cells_in, source, bin);
  } catch (const bpp::InputError& e) {
    throw bpp::InputError(std::string(e.what()) + " (sides in millimetres, rounded up to cells of " + number(r) +
                          " mm)");
  }
}

bpp::SequenceSet read_sequences_mm_file(const std::string& path, double r, const bpp::Bin& bin) {
  std::ifstream in = open_file(path, "sequence");
  return read_sequences_mm(in, path, r, bin);
}

bpp::PlacementSet read_placements_mm(std::istream& in, const std::string& source, double r) {
  const char* names[8] = {"sequence", "step", "x", "y", "z", "dx", "dy", "dz"};
  const std::string cells = to_cells_text(in, source, [&](std::vector<std::string>& f, const std::string& where) {
    for (size_t i = 2; i < f.size() && i < 8; ++i) {
      const double mm = mm_number(f[i], where + ": " + names[i]);
      const double q = std::round(mm / r);
      if (std::abs(mm / r - q) > 1e-6 * std::max(1.0, std::abs(q)))
        throw bpp::InputError(where + ": " + names[i] + " " + f[i] + " mm is not a whole number of cells of " +
                              number(r) + " mm (--resolution-mm): expected the placements of grevit eval with the same "
                              "--resolution-mm");
      f[i] = std::to_string(static_cast<long>(q));
    }
  });
  std::istringstream cells_in(cells);
  return bpp::read_placements(cells_in, source);
}

bpp::PlacementSet read_placements_mm_file(const std::string& path, double r) {
  std::ifstream in = open_file(path, "placements");
  return read_placements_mm(in, path, r);
}

std::string mm_field(int cells, double r) {
  const double mm = cells_to_mm(cells, r);
  for (int precision : {15, 17}) {
    std::ostringstream s;
    s.precision(precision);
    s << mm;
    if (precision == 17 || std::strtod(s.str().c_str(), nullptr) == mm) return s.str();
  }
  return {};
}

FlagSpec resolution_mm_flag_spec() {
  return {"resolution-mm", "R",
          "millimetres per cell: --bin and the sequence file (and placements files) are then in millimetres, the bin "
          "floor(side / R) cells, each block rounded up to whole cells (docs/millimetres.md)",
          false, ""};
}

Grid grid_flags(const Flags& flags) {
  if (!flags.has("resolution-mm")) return Grid{bin_flag(flags), 0};
  const std::string who = "grevit " + flags.command() + ": ";
  Grid g;
  g.resolution_mm = flags.get_double("resolution-mm", -1e300, 1e300);
  try {
    check_resolution_mm(g.resolution_mm, "--resolution-mm");
    g.bin = parse_bin_mm(flags.get("bin"), g.resolution_mm, "--bin");
  } catch (const bpp::InputError& e) {
    throw UsageError(who + e.what());
  }
  try {
    g.bin.stability = bpp::parse_stability(flags.get("stability"));
  } catch (const bpp::InputError& e) {
    throw UsageError(who + "--stability: " + e.what());
  }
  return g;
}

bpp::SequenceSet read_sequences_of(const Grid& grid, const std::string& path) {
  return grid.millimetres() ? read_sequences_mm_file(path, grid.resolution_mm, grid.bin)
                            : bpp::read_sequences_file(path, grid.bin);
}

bpp::PlacementSet read_placements_of(const Grid& grid, const std::string& path) {
  return grid.millimetres() ? read_placements_mm_file(path, grid.resolution_mm) : bpp::read_placements_file(path);
}

}  // namespace grevit::cli
