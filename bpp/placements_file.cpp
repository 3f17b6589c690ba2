#include "bpp/placements_file.h"

#include <algorithm>
#include <charconv>
#include <fstream>
#include <istream>

namespace grevit::bpp {

namespace {

bool parse_non_negative(const std::string& text, long& out) {
  if (text.empty()) return false;
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, out);
  return ec == std::errc() && ptr == end && out >= 0;
}

}  // namespace

PlacementSet read_placements(std::istream& in, const std::string& source) {
  static const char* kHeader = "sequence,step,x,y,z,dx,dy,dz";
  static const char* kNames[8] = {"sequence", "step", "x", "y", "z", "dx", "dy", "dz"};
  PlacementSet set;
  std::string line;
  long line_no = 1;
  auto fail = [&](const std::string& what) {
    return InputError(source + ":" + std::to_string(line_no) + ": " + what);
  };
  if (!std::getline(in, line)) throw fail(std::string("empty file: expected the header '") + kHeader + "'");
  if (!line.empty() && line.back() == '\r') line.pop_back();
  if (line != kHeader) throw fail("header '" + line + "': expected '" + kHeader + "' (a grevit eval --placements file)");
  long last_sequence = -1;
  while (std::getline(in, line)) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) continue;
    std::vector<std::string> fields;
    for (size_t pos = 0;;) {
      const size_t comma = line.find(',', pos);
      fields.push_back(line.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos));
      if (comma == std::string::npos) break;
      pos = comma + 1;
    }
    if (fields.size() != 8)
      throw fail("'" + line + "' has " + std::to_string(fields.size()) + " fields: expected 8 (" + kHeader + ")");
    long v[8];
    for (int i = 0; i < 8; ++i) {
      if (!parse_non_negative(fields[static_cast<size_t>(i)], v[i]) || v[i] > 1000000000L)
        throw fail(std::string(kNames[i]) + " = '" + fields[static_cast<size_t>(i)] + "': expected a non-negative integer");
    }
    for (int i = 5; i < 8; ++i) {
      if (v[i] < 1 || v[i] > kMaxBinSide)
        throw fail(std::string(kNames[i]) + " = " + std::to_string(v[i]) + ": expected an extent in 1.." +
                   std::to_string(kMaxBinSide));
    }
    if (v[0] < last_sequence)
      throw fail("sequence " + std::to_string(v[0]) + " after sequence " + std::to_string(last_sequence) +
                 ": expected non-decreasing sequence ids");
    last_sequence = v[0];
    auto& placed = set[v[0]];
    if (v[1] != static_cast<long>(placed.size()))
      throw fail("sequence " + std::to_string(v[0]) + ", step " + std::to_string(v[1]) + ": expected step " +
                 std::to_string(placed.size()) + " (steps run 0, 1, 2, ... within a sequence)");
    Placement p;
    p.x = static_cast<int>(v[2]);
    p.y = static_cast<int>(v[3]);
    p.z = static_cast<int>(v[4]);
    p.dx = static_cast<int>(v[5]);
    p.dy = static_cast<int>(v[6]);
    p.dz = static_cast<int>(v[7]);
    placed.push_back(p);
  }
  if (in.bad()) throw InputError(source + ": read error");
  return set;
}

PlacementSet read_placements_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InputError(path + ": cannot open the placements file");
  return read_placements(in, path);
}

State replay_placements(const Bin& bin, const std::vector<Block>& blocks, const std::vector<Placement>& placements,
                        const std::string& source, long sequence, long steps) {
  const std::string where = source + ": sequence " + std::to_string(sequence);
  if (placements.size() > blocks.size())
    throw InputError(where + " has " + std::to_string(placements.size()) + " placements but only " +
                     std::to_string(blocks.size()) + " blocks in its sequence file (wrong sequence file?)");
  State state(bin);
  State snapshot = state;
  for (size_t k = 0; k < placements.size(); ++k) {
    if (static_cast<long>(k) == steps) snapshot = state;
    const Placement& p = placements[k];
    const Block& b = blocks[k];
    const std::string at = where + ", step " + std::to_string(k) + " (" + std::to_string(p.dx) + "x" +
                           std::to_string(p.dy) + "x" + std::to_string(p.dz) + " at " + std::to_string(p.x) + "," +
                           std::to_string(p.y) + "," + std::to_string(p.z) + ")";
    int placed[3] = {p.dx, p.dy, p.dz}, arrived[3] = {b.x, b.y, b.z};
    std::sort(placed, placed + 3);
    std::sort(arrived, arrived + 3);
    if (!std::equal(placed, placed + 3, arrived))
      throw InputError(at + ": not an orientation of its block " + std::to_string(b.x) + "x" + std::to_string(b.y) +
                       "x" + std::to_string(b.z) + " (wrong sequence file?)");
    const Dims d{p.dx, p.dy, p.dz, b.density};
    const PlacementCheck check = evaluate_placement(state, d, p.x, p.y);
    if (!check.inside) throw InputError(at + ": outside the bin " + to_string(bin));
    if (check.z != p.z)
      throw InputError(at + ": the highest cell under it is at z = " + std::to_string(check.z) +
                       ", so it would rest there, not at z = " + std::to_string(p.z));
    if (!check.fits_height) throw InputError(at + ": above the bin's height " + std::to_string(bin.Z));
    if (!check.stable)
      throw InputError(at + ": unstable (fails the " + stability_name(bin.stability) + " stability rule)");
    apply_placement(state, d, p.x, p.y);
  }
  return steps < 0 || steps >= static_cast<long>(placements.size()) ? state : snapshot;
}

}  // namespace grevit::bpp
