#include "bpp/sequences.h"

#include <charconv>
#include <cmath>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <istream>
#include <ostream>
#include <sstream>

#include "bpp/rng.h"

namespace grevit::bpp {

Dataset parse_dataset(const std::string& name) {
  if (name == "random") return Dataset::Random;
  if (name == "cut1" || name == "cut-1") return Dataset::Cut1;
  if (name == "cut2" || name == "cut-2") return Dataset::Cut2;
  throw InputError("dataset '" + name + "': expected one of random, cut1, cut2");
}

std::string dataset_name(Dataset d) {
  switch (d) {
    case Dataset::Random: return "random";
    case Dataset::Cut1: return "cut1";
    case Dataset::Cut2: return "cut2";
  }
  return "?";
}

std::string dataset_display_name(Dataset d) {
  switch (d) {
    case Dataset::Random: return "Random";
    case Dataset::Cut1: return "CUT-1";
    case Dataset::Cut2: return "CUT-2";
  }
  return "?";
}

int max_block_side(const Bin& bin) {
  validate_bin(bin);
  const int m = std::min({bin.X, bin.Y, bin.Z}) / 2;
  if (m < 2) {
    throw InputError("bin " + to_string(bin) +
                     ": block sides run 2..floor(min side / 2), so every bin side must be at least 4");
  }
  return m;
}

int random_sequence_length(const Bin& bin) { return (bin.volume() + 7) / 8; }

std::vector<Block> generate_random(const Bin& bin, uint64_t seed) {
  const int smax = max_block_side(bin);
  Rng rng(seed);
  std::vector<Block> seq(static_cast<size_t>(random_sequence_length(bin)));
  for (auto& b : seq) {
    b.x = rng.uniform_int(2, smax);
    b.y = rng.uniform_int(2, smax);
    b.z = rng.uniform_int(2, smax);
  }
  return seq;
}

bool decomposable(int len, int lo, int hi) {
  if (len < lo) return false;
  for (int k = 1; k * lo <= len; ++k)
    if (len <= k * hi) return true;
  return false;
}

std::vector<CutPiece> cut_bin(const Bin& bin, int lo, int hi, Rng& rng) {
  if (lo < 1 || hi < lo) throw InputError("block sides " + std::to_string(lo) + ".." + std::to_string(hi) +
                                          ": expected 1 <= lo <= hi");
  const int sides[3] = {bin.X, bin.Y, bin.Z};
  for (int a = 0; a < 3; ++a) {
    if (!decomposable(sides[a], lo, hi)) {
      throw InputError("bin " + to_string(bin) + ": a side of " + std::to_string(sides[a]) +
                       " cannot be cut into pieces of " + std::to_string(lo) + ".." + std::to_string(hi) +
                       (lo == 2 && hi == 2 ? " (with a max side of 2 every bin side must be even)" : ""));
    }
  }
  std::vector<CutPiece> done;
  std::vector<CutPiece> work{CutPiece{0, 0, 0, bin.X, bin.Y, bin.Z, false}};
  while (!work.empty()) {
    CutPiece p = work.back();
    work.pop_back();
    int* ext[3] = {&p.dx, &p.dy, &p.dz};
    int axes[3], na = 0;
    for (int a = 0; a < 3; ++a)
      if (*ext[a] > hi) axes[na++] = a;
    if (na == 0) {
      done.push_back(p);
      continue;
    }
    const int axis = axes[rng.below(static_cast<uint64_t>(na))];
    const int len = *ext[axis];
    int cuts[kMaxBinHeight], nc = 0;  // len <= the longest bin side
    for (int c = lo; c <= len - lo; ++c)
      if (decomposable(c, lo, hi) && decomposable(len - c, lo, hi)) cuts[nc++] = c;
    const int c = cuts[rng.below(static_cast<uint64_t>(nc))];
    auto [lo_piece, hi_piece] = split_piece(p, axis, c);
    work.push_back(hi_piece);
    work.push_back(lo_piece);  // processed first
  }
  return done;
}

std::pair<CutPiece, CutPiece> split_piece(const CutPiece& p, int axis, int at) {
  CutPiece lo = p, hi = p;
  int* lo_ext[3] = {&lo.dx, &lo.dy, &lo.dz};
  int* hi_ext[3] = {&hi.dx, &hi.dy, &hi.dz};
  int* hi_pos[3] = {&hi.x, &hi.y, &hi.z};
  const int len = *lo_ext[axis];
  *lo_ext[axis] = at;
  *hi_ext[axis] = len - at;
  *hi_pos[axis] += at;
  return {lo, hi};
}

void order_bottom_up(std::vector<CutPiece>& pieces, bool swap_xy, Rng& rng) {
  // Shuffle first (Fisher-Yates) so that pieces of one z level come in random order rather than in
  // the neat order of the cutting recursion; then a stable sort by the z of the min corner.
  for (size_t i = pieces.size(); i > 1; --i) std::swap(pieces[i - 1], pieces[rng.below(i)]);
  std::stable_sort(pieces.begin(), pieces.end(), [](const CutPiece& a, const CutPiece& b) { return a.z < b.z; });
  if (swap_xy)
    for (auto& p : pieces) p.swapped = rng.coin();
}

void order_stacking(const Bin& bin, std::vector<CutPiece>& pieces, bool swap_xy, Rng& rng) {
  std::vector<int> hmap(static_cast<size_t>(bin.cells()), 0);
  std::vector<char> emitted(pieces.size(), 0);
  std::vector<CutPiece> order;
  order.reserve(pieces.size());
  std::vector<size_t> cand;
  while (order.size() < pieces.size()) {
    cand.clear();
    for (size_t i = 0; i < pieces.size(); ++i) {
      if (emitted[i]) continue;
      const CutPiece& p = pieces[i];
      bool ready = true;
      for (int x = p.x; x < p.x + p.dx && ready; ++x)
        for (int y = p.y; y < p.y + p.dy && ready; ++y) ready = hmap[static_cast<size_t>(x * bin.Y + y)] == p.z;
      if (ready) cand.push_back(i);
    }
    // The lowest unemitted piece touching the lowest column is always ready, so cand is never empty.
    const size_t pick = cand[rng.below(cand.size())];
    CutPiece p = pieces[pick];
    emitted[pick] = 1;
    for (int x = p.x; x < p.x + p.dx; ++x)
      for (int y = p.y; y < p.y + p.dy; ++y) hmap[static_cast<size_t>(x * bin.Y + y)] = p.z + p.dz;
    if (swap_xy) p.swapped = rng.coin();
    order.push_back(p);
  }
  pieces = std::move(order);
}

std::vector<CutPiece> generate_cut(const Bin& bin, Dataset dataset, uint64_t seed) {
  if (dataset == Dataset::Random) throw std::invalid_argument("generate_cut: dataset must be cut1 or cut2");
  const int smax = max_block_side(bin);
  Rng rng(seed);
  std::vector<CutPiece> pieces = cut_bin(bin, 2, smax, rng);
  if (dataset == Dataset::Cut1)
    order_bottom_up(pieces, true, rng);
  else
    order_stacking(bin, pieces, true, rng);  // CUT-2: random stacking order
  return pieces;
}

std::vector<Block> generate_sequence(Dataset dataset, const Bin& bin, uint64_t seed) {
  if (dataset == Dataset::Random) return generate_random(bin, seed);
  std::vector<CutPiece> pieces = generate_cut(bin, dataset, seed);
  std::vector<Block> seq;
  seq.reserve(pieces.size());
  for (const auto& p : pieces) seq.push_back(p.block());
  return seq;
}

std::vector<std::vector<Block>> generate_sequences(Dataset dataset, const Bin& bin, int count, uint64_t seed) {
  if (count < 1) throw InputError("count = " + std::to_string(count) + ": expected a positive integer");
  std::vector<std::vector<Block>> set;
  set.reserve(static_cast<size_t>(count));
  for (int i = 0; i < count; ++i) set.push_back(generate_sequence(dataset, bin, sequence_seed(seed, static_cast<uint64_t>(i))));
  return set;
}

std::string format_density(double density) {
  char buf[32];
  const auto r = std::to_chars(buf, buf + sizeof buf, density);  // shortest text that reads back exactly
  return std::string(buf, r.ptr);
}

bool has_densities(const SequenceSet& set) {
  for (const auto& seq : set)
    for (const Block& b : seq)
      if (b.density != 1.0) return true;
  return false;
}

void validate_block(const Block& b, const std::string& where) {
  const int sides[3] = {b.x, b.y, b.z};
  const char* names[3] = {"x", "y", "z"};
  for (int i = 0; i < 3; ++i)
    if (sides[i] < 1 || sides[i] > kMaxBlockSide)
      throw InputError(where + ": " + names[i] + " = " + std::to_string(sides[i]) + ": expected a block side in 1.." +
                       std::to_string(kMaxBlockSide));
  if (!(std::isfinite(b.density) && b.density > 0))
    throw InputError(where + ": density = " + format_density(b.density) + ": expected a positive finite number");
}

void write_sequences(std::ostream& out, const SequenceSet& set) {
  // Checked first, so that nothing is written that read_sequences would refuse.
  for (size_t s = 0; s < set.size(); ++s) {
    if (set[s].empty())
      throw InputError("sequence " + std::to_string(s) + " is empty: a sequence file has at least one block per sequence");
    for (size_t k = 0; k < set[s].size(); ++k)
      validate_block(set[s][k], "sequence " + std::to_string(s) + ", block " + std::to_string(k));
  }
  const bool densities = has_densities(set);
  write_sequences_header(out, densities);
  for (size_t s = 0; s < set.size(); ++s) write_sequence_rows(out, s, set[s], densities);
}

void write_sequences_header(std::ostream& out, bool with_density) {
  out << (with_density ? "sequence,x,y,z,density\n" : "sequence,x,y,z\n");
}

void write_sequence_rows(std::ostream& out, size_t id, const std::vector<Block>& sequence, bool with_density) {
  for (const Block& b : sequence) {
    out << id << ',' << b.x << ',' << b.y << ',' << b.z;
    if (with_density) out << ',' << format_density(b.density);
    out << '\n';
  }
}

void write_sequences_file(const std::string& path, const SequenceSet& set) {
  std::ofstream out(path);
  if (!out) throw InputError(path + ": cannot open for writing");
  write_sequences(out, set);
  out.flush();
  if (!out) throw InputError(path + ": write failed");
}

namespace {

// Parses a non-negative decimal integer (no sign, no spaces); false on anything else or overflow.
bool parse_uint(const std::string& s, long& v) {
  if (s.empty() || s.size() > 9) return false;
  v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return false;
    v = v * 10 + (c - '0');
  }
  return true;
}

}  // namespace

SequenceSet read_sequences(std::istream& in, const std::string& source, const std::optional<Bin>& bin) {
  SequenceSet set;
  std::string line;
  long line_no = 0;
  auto fail = [&](const std::string& what) -> InputError {
    return InputError(source + ":" + std::to_string(line_no) + ": " + what);
  };
  if (!std::getline(in, line)) {
    line_no = 1;
    throw fail("empty file: expected the header 'sequence,x,y,z' (or 'sequence,x,y,z,density')");
  }
  line_no = 1;
  if (!line.empty() && line.back() == '\r') line.pop_back();
  if (line.rfind("\xEF\xBB\xBF", 0) == 0) line.erase(0, 3);  // a UTF-8 byte order mark, and only that
  const bool with_density = line == "sequence,x,y,z,density";
  if (line != "sequence,x,y,z" && !with_density) {
    const std::string shown = line.size() > 80 ? line.substr(0, 80) + "..." : line;
    throw fail("header '" + shown + "': expected 'sequence,x,y,z' or 'sequence,x,y,z,density'");
  }
  const size_t num_fields = with_density ? 5 : 4;
  std::vector<int> bin_sorted;
  if (bin) bin_sorted = {bin->X, bin->Y, bin->Z};
  std::sort(bin_sorted.begin(), bin_sorted.end());
  while (std::getline(in, line)) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) continue;  // blank lines (e.g. at the end) are ignored
    std::vector<std::string> fields;
    size_t pos = 0;
    while (true) {
      const size_t c = line.find(',', pos);
      fields.push_back(line.substr(pos, c == std::string::npos ? std::string::npos : c - pos));
      if (c == std::string::npos) break;
      pos = c + 1;
    }
    if (fields.size() != num_fields) {
      const std::string shown = line.size() > 80 ? line.substr(0, 80) + "..." : line;
      throw fail("'" + shown + "' has " + std::to_string(fields.size()) + " fields: expected " +
                 (with_density ? "5 (sequence,x,y,z,density)" : "4 (sequence,x,y,z)"));
    }
    long v[4];
    const char* names[4] = {"sequence", "x", "y", "z"};
    for (int i = 0; i < 4; ++i) {
      if (!parse_uint(fields[static_cast<size_t>(i)], v[i])) {
        throw fail(std::string(names[i]) + " = '" + fields[static_cast<size_t>(i)] + "': expected " +
                   (i == 0 ? "a non-negative integer" : "a positive integer"));
      }
    }
    for (int i = 1; i < 4; ++i) {
      if (v[i] < 1 || v[i] > kMaxBlockSide) {
        throw fail(std::string(names[i]) + " = " + std::to_string(v[i]) + ": expected a block side in 1.." +
                   std::to_string(kMaxBlockSide));
      }
    }
    double density = 1.0;
    if (with_density) {
      const std::string& f = fields[4];
      const auto r = std::from_chars(f.data(), f.data() + f.size(), density);
      if (f.empty() || r.ec != std::errc() || r.ptr != f.data() + f.size() || !std::isfinite(density) || !(density > 0)) {
        const std::string shown = f.size() > 40 ? f.substr(0, 40) + "..." : f;
        throw fail("density = '" + shown + "': expected a positive number (mass per cell), e.g. 0.5");
      }
    }
    const long expected_new = static_cast<long>(set.size());
    if (v[0] == expected_new) {
      set.emplace_back();
    } else if (set.empty() || v[0] != expected_new - 1) {
      throw fail("sequence id " + std::to_string(v[0]) + ": expected " +
                 (set.empty() ? std::string("0 (ids start at 0)")
                              : std::to_string(expected_new - 1) + " or " + std::to_string(expected_new) +
                                    " (ids are contiguous and non-decreasing)"));
    }
    Block b{static_cast<int>(v[1]), static_cast<int>(v[2]), static_cast<int>(v[3]), density};
    if (bin) {
      int s[3] = {b.x, b.y, b.z};
      std::sort(s, s + 3);
      if (s[0] > bin_sorted[0] || s[1] > bin_sorted[1] || s[2] > bin_sorted[2]) {
        throw fail("block " + std::to_string(b.x) + "x" + std::to_string(b.y) + "x" + std::to_string(b.z) +
                   " does not fit the bin " + to_string(*bin) + " in any orientation");
      }
    }
    set.back().push_back(b);
  }
  if (in.bad()) throw fail("read error");
  if (set.empty()) throw fail("no blocks: expected at least one row after the header");
  return set;
}

SequenceSet read_sequences_file(const std::string& path, const std::optional<Bin>& bin) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) throw InputError(path + ": is a directory, not a sequence file");
  std::ifstream in(path);
  if (!in) throw InputError(path + ": cannot open the sequence file");
  return read_sequences(in, path, bin);
}

}  // namespace grevit::bpp
