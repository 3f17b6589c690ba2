#include "millimetres.h"

#include <cmath>
#include <sstream>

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
                            limit_name[i] + "): use a resolution_mm of at least " + number(bin_mm[i] / limit[i]));
    cells[i] = static_cast<int>(q);
  }
  return bpp::Bin{cells[0], cells[1], cells[2]};
}

std::array<int, 3> box_cells(const std::array<double, 3>& box_mm, double r, const std::string& field) {
  std::array<int, 3> cells{};
  for (size_t i = 0; i < 3; ++i) {
    check_side(box_mm[i], at(field, i));
    const double q = std::ceil(quotient(box_mm[i], r));
    if (q > bpp::kMaxBlockSide)
      throw bpp::InputError("'" + at(field, i) + "' " + number(box_mm[i]) + " mm at " + number(r) + " mm per cell is " +
                            number(q) + " cells, more than any bin holds (" + std::to_string(bpp::kMaxBlockSide) + ")");
    cells[i] = static_cast<int>(q);
  }
  return cells;
}

std::string mm_text(const std::array<double, 3>& mm) {
  return number(mm[0]) + "x" + number(mm[1]) + "x" + number(mm[2]) + " mm";
}

}  // namespace grevit::cli
