#include "bpp/items.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

namespace grevit::bpp {

using nlohmann::json;

namespace {

constexpr int kMaxSequenceLength = 100000;
constexpr int kMaxPerfectFillTries = 1000;

const char* kind_name(ItemDistribution::Kind k) {
  switch (k) {
    case ItemDistribution::Kind::Uniform: return "uniform";
    case ItemDistribution::Kind::Catalogue: return "catalogue";
    case ItemDistribution::Kind::PerfectFill: return "perfect-fill";
    case ItemDistribution::Kind::Mixture: return "mixture";
  }
  return "?";
}

const char* order_name(ItemDistribution::FillOrder o) {
  switch (o) {
    case ItemDistribution::FillOrder::BottomUp: return "bottom-up";
    case ItemDistribution::FillOrder::Stacking: return "stacking";
    case ItemDistribution::FillOrder::Random: return "random";
  }
  return "?";
}

std::string block_text(const Block& b) {
  return std::to_string(b.x) + "x" + std::to_string(b.y) + "x" + std::to_string(b.z);
}

// True iff `block` fits `bin` in one of its first num_orientations orientations.
bool fits(const Block& block, const Bin& bin, int num_orientations) {
  for (int o = 0; o < num_orientations; ++o) {
    const Dims d = oriented(block, o);
    if (d.w <= bin.X && d.l <= bin.Y && d.h <= bin.Z) return true;
  }
  return false;
}

double uniform01(Rng& rng) { return static_cast<double>(rng.next() >> 11) * 0x1p-53; }

// Index drawn with probability weights[i] / sum (weights >= 0, sum > 0).
size_t weighted_pick(const std::vector<double>& weights, Rng& rng) {
  double total = 0;
  for (double w : weights) total += w;
  double u = uniform01(rng) * total;
  for (size_t i = 0; i < weights.size(); ++i) {
    if (u < weights[i]) return i;
    u -= weights[i];
  }
  for (size_t i = weights.size(); i > 0; --i)  // rounding at the very top: the last positive weight
    if (weights[i - 1] > 0) return i - 1;
  return 0;
}

// The JSON reader: every error names the source, the field's path and what was expected.
class Reader {
 public:
  explicit Reader(std::string source) : source_(std::move(source)) {}

  [[noreturn]] void fail(const std::string& path, const std::string& what) const {
    throw InputError(source_ + ": " + (path.empty() ? std::string() : "'" + path + "': ") + what);
  }

  int integer(const json& v, const std::string& path, int lo, int hi) const {
    if (!v.is_number_integer())
      fail(path, "expected an integer in " + std::to_string(lo) + ".." + std::to_string(hi) + ", got " + v.dump());
    const auto x = v.get<int64_t>();
    if (x < lo || x > hi)
      fail(path, "expected an integer in " + std::to_string(lo) + ".." + std::to_string(hi) + ", got " +
                     std::to_string(x));
    return static_cast<int>(x);
  }

  double weight(const json& v, const std::string& path) const {
    if (!v.is_number() || !std::isfinite(v.get<double>()) || v.get<double>() < 0)
      fail(path, "expected a non-negative number, got " + v.dump());
    return v.get<double>();
  }

  SideRange range(const json& v, const std::string& path) const {
    if (!v.is_array() || v.size() != 2)
      fail(path, "expected [lo, hi] with 1 <= lo <= hi <= " + std::to_string(kMaxBlockSide) + ", got " + v.dump());
    SideRange r{integer(v[0], path + "[0]", 1, kMaxBlockSide), integer(v[1], path + "[1]", 1, kMaxBlockSide)};
    if (r.lo > r.hi) fail(path, "lo " + std::to_string(r.lo) + " is above hi " + std::to_string(r.hi));
    return r;
  }

  void only_keys(const json& v, const std::string& path, const std::vector<std::string>& allowed) const {
    for (auto it = v.begin(); it != v.end(); ++it) {
      if (std::find(allowed.begin(), allowed.end(), it.key()) != allowed.end()) continue;
      std::string list;
      for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
      fail(path.empty() ? it.key() : path + "." + it.key(), "unknown field; expected one of " + list);
    }
  }

  const std::string& source() const { return source_; }

 private:
  std::string source_;
};

std::string join(const std::string& path, const std::string& key) { return path.empty() ? key : path + "." + key; }

}  // namespace

struct ItemDistributionParser {
  static ItemDistribution node(const json& v, const Reader& r, const std::string& path) {
    if (!v.is_object()) r.fail(path, "expected an object {\"kind\": ...}, got " + v.dump());
    if (!v.contains("kind") || !v["kind"].is_string())
      r.fail(join(path, "kind"), "missing or not a string: expected uniform, catalogue, perfect-fill or mixture");
    ItemDistribution d;
    const std::string kind = v["kind"].get<std::string>();
    if (v.contains("name")) {
      if (!v["name"].is_string() || v["name"].get<std::string>().size() > 200)
        r.fail(join(path, "name"), "expected a string of at most 200 characters");
      d.name_ = v["name"].get<std::string>();
    }
    auto read_sides = [&](bool per_axis_allowed) {
      if (!v.contains("sides")) return;
      const json& s = v["sides"];
      d.has_sides_ = true;
      if (s.is_object() && per_axis_allowed) {
        r.only_keys(s, join(path, "sides"), {"x", "y", "z"});
        const char* axes[3] = {"x", "y", "z"};
        for (int a = 0; a < 3; ++a) {
          if (!s.contains(axes[a])) r.fail(join(path, "sides"), std::string("missing the range of ") + axes[a]);
          d.sides_[a] = r.range(s[axes[a]], join(path, "sides") + "." + axes[a]);
        }
      } else {
        const SideRange all = r.range(s, join(path, "sides"));
        for (auto& x : d.sides_) x = all;
      }
    };
    auto read_length = [&] {
      if (v.contains("length")) d.length_ = r.integer(v["length"], join(path, "length"), 1, kMaxSequenceLength);
    };
    if (kind == "uniform") {
      d.kind_ = ItemDistribution::Kind::Uniform;
      r.only_keys(v, path, {"kind", "name", "sides", "length"});
      read_sides(true);
      read_length();
    } else if (kind == "catalogue") {
      d.kind_ = ItemDistribution::Kind::Catalogue;
      r.only_keys(v, path, {"kind", "name", "boxes", "length"});
      const std::string bp = join(path, "boxes");
      if (!v.contains("boxes") || !v["boxes"].is_array() || v["boxes"].empty())
        r.fail(bp, "expected a non-empty list of {\"size\": [a, b, c], \"weight\": w}");
      if (v["boxes"].size() > 10000) r.fail(bp, "more than 10000 boxes");
      double total = 0;
      for (size_t i = 0; i < v["boxes"].size(); ++i) {
        const json& b = v["boxes"][i];
        const std::string p = bp + "[" + std::to_string(i) + "]";
        if (!b.is_object()) r.fail(p, "expected {\"size\": [a, b, c], \"weight\": w}, got " + b.dump());
        r.only_keys(b, p, {"size", "weight"});
        if (!b.contains("size") || !b["size"].is_array() || b["size"].size() != 3)
          r.fail(p + ".size", "expected [a, b, c], three sides in 1.." + std::to_string(kMaxBlockSide));
        ItemDistribution::Box box;
        box.size = Block{r.integer(b["size"][0], p + ".size[0]", 1, kMaxBlockSide),
                         r.integer(b["size"][1], p + ".size[1]", 1, kMaxBlockSide),
                         r.integer(b["size"][2], p + ".size[2]", 1, kMaxBlockSide)};
        if (b.contains("weight")) box.weight = r.weight(b["weight"], p + ".weight");
        total += box.weight;
        d.boxes_.push_back(box);
      }
      if (!(total > 0)) r.fail(bp, "every weight is 0: nothing can be drawn");
      read_length();
    } else if (kind == "perfect-fill") {
      d.kind_ = ItemDistribution::Kind::PerfectFill;
      r.only_keys(v, path, {"kind", "name", "sides", "count", "order", "swap_xy", "cuts"});
      read_sides(false);
      if (v.contains("count")) d.count_ = r.integer(v["count"], join(path, "count"), 1, kMaxBinSide * kMaxBinSide * kMaxBinSide);
      if (v.contains("order")) {
        const json& o = v["order"];
        const std::string name = o.is_string() ? o.get<std::string>() : o.dump();
        if (name == "random") d.order_ = ItemDistribution::FillOrder::Random;
        else if (name == "bottom-up") d.order_ = ItemDistribution::FillOrder::BottomUp;
        else if (name == "stacking") d.order_ = ItemDistribution::FillOrder::Stacking;
        else r.fail(join(path, "order"), "'" + name + "': expected random, bottom-up (CUT-1) or stacking (CUT-2)");
      }
      if (v.contains("cuts")) {
        const json& c = v["cuts"];
        const std::string name = c.is_string() ? c.get<std::string>() : c.dump();
        if (name == "guillotine") d.cuts_ = ItemDistribution::Cuts::Guillotine;
        else if (name == "grid") d.cuts_ = ItemDistribution::Cuts::Grid;
        else r.fail(join(path, "cuts"), "'" + name + "': expected guillotine or grid");
        if (d.cuts_ == ItemDistribution::Cuts::Grid && d.count_ == 0)
          r.fail(join(path, "cuts"), "grid cuts need 'count' (the number of blocks, nx * ny * nz)");
      }
      if (v.contains("swap_xy")) {
        if (!v["swap_xy"].is_boolean()) r.fail(join(path, "swap_xy"), "expected true or false");
        d.swap_xy_ = v["swap_xy"].get<bool>();
      }
    } else if (kind == "mixture") {
      d.kind_ = ItemDistribution::Kind::Mixture;
      r.only_keys(v, path, {"kind", "name", "of", "weights"});
      const std::string op = join(path, "of");
      if (!v.contains("of") || !v["of"].is_array() || v["of"].empty())
        r.fail(op, "expected a non-empty list of distributions");
      if (v["of"].size() > 100) r.fail(op, "more than 100 distributions");
      for (size_t i = 0; i < v["of"].size(); ++i)
        d.parts_.push_back(node(v["of"][i], r, op + "[" + std::to_string(i) + "]"));
      if (v.contains("weights")) {
        const std::string wp = join(path, "weights");
        if (!v["weights"].is_array() || v["weights"].size() != d.parts_.size())
          r.fail(wp, "expected " + std::to_string(d.parts_.size()) + " numbers, one per distribution of 'of'");
        double total = 0;
        for (size_t i = 0; i < d.parts_.size(); ++i) {
          d.weights_.push_back(r.weight(v["weights"][i], wp + "[" + std::to_string(i) + "]"));
          total += d.weights_.back();
        }
        if (!(total > 0)) r.fail(wp, "every weight is 0: nothing can be drawn");
      }
    } else {
      r.fail(join(path, "kind"), "'" + kind + "': expected uniform, catalogue, perfect-fill or mixture");
    }
    return d;
  }

  static json to_json(const ItemDistribution& d) {
    json j;
    j["kind"] = kind_name(d.kind_);
    if (!d.name_.empty()) j["name"] = d.name_;
    if (d.has_sides_) {
      if (d.sides_[0] == d.sides_[1] && d.sides_[1] == d.sides_[2]) {
        j["sides"] = {d.sides_[0].lo, d.sides_[0].hi};
      } else {
        j["sides"] = {{"x", {d.sides_[0].lo, d.sides_[0].hi}},
                      {"y", {d.sides_[1].lo, d.sides_[1].hi}},
                      {"z", {d.sides_[2].lo, d.sides_[2].hi}}};
      }
    }
    if (d.length_ > 0) j["length"] = d.length_;
    if (d.kind_ == ItemDistribution::Kind::Catalogue) {
      j["boxes"] = json::array();
      for (const auto& b : d.boxes_) j["boxes"].push_back({{"size", {b.size.x, b.size.y, b.size.z}}, {"weight", b.weight}});
    }
    if (d.kind_ == ItemDistribution::Kind::PerfectFill) {
      if (d.count_ > 0) j["count"] = d.count_;
      j["order"] = order_name(d.order_);
      if (d.cuts_ == ItemDistribution::Cuts::Grid) j["cuts"] = "grid";
      if (!d.swap_xy_) j["swap_xy"] = false;
    }
    if (d.kind_ == ItemDistribution::Kind::Mixture) {
      j["of"] = json::array();
      for (const auto& p : d.parts_) j["of"].push_back(to_json(p));
      if (!d.weights_.empty()) j["weights"] = d.weights_;
    }
    return j;
  }
};

ItemDistribution ItemDistribution::parse(const std::string& json_text, const std::string& source) {
  json j;
  try {
    j = json::parse(json_text);
  } catch (const json::exception& e) {  // parse_error, and out_of_range for numbers like 1e99999
    throw InputError(source + ": not valid JSON (" + e.what() + ")");
  }
  return ItemDistributionParser::node(j, Reader(source), "");
}

ItemDistribution ItemDistribution::read_file(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) throw InputError(path + ": is a directory, expected an items JSON file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path + ": cannot open the items file");
  std::string text;
  char buf[4096];
  while (in.read(buf, sizeof buf) || in.gcount() > 0) {
    text.append(buf, static_cast<size_t>(in.gcount()));
    if (text.size() > (size_t{1} << 20)) throw InputError(path + ": larger than 1 MiB; an items file is a small JSON object");
  }
  if (in.bad()) throw InputError(path + ": read error");
  return parse(text, path);
}

ItemDistribution ItemDistribution::builtin(Dataset dataset) {
  ItemDistribution d;
  d.name_ = dataset_name(dataset);
  if (dataset == Dataset::Random) return d;
  d.kind_ = Kind::PerfectFill;
  d.order_ = dataset == Dataset::Cut1 ? FillOrder::BottomUp : FillOrder::Stacking;
  return d;
}

ItemDistribution ItemDistribution::builtin_mixed() {
  ItemDistribution d;
  d.kind_ = Kind::Mixture;
  d.name_ = "mixed";
  for (Dataset s : {Dataset::Random, Dataset::Cut1, Dataset::Cut2}) d.parts_.push_back(builtin(s));
  return d;
}

std::string ItemDistribution::to_json() const { return ItemDistributionParser::to_json(*this).dump(); }

std::string ItemDistribution::label() const { return name_.empty() ? kind_name(kind_) : name_; }

SideRange ItemDistribution::range(int axis, const Bin& bin) const {
  if (has_sides_) return sides_[axis];
  return SideRange{2, max_block_side(bin)};
}

int ItemDistribution::sequence_length(const Bin& bin) const {
  if (length_ > 0) return length_;
  long smallest = 0;
  if (kind_ == Kind::Uniform) {
    smallest = long{range(0, bin).lo} * range(1, bin).lo * range(2, bin).lo;
  } else {
    smallest = long{kMaxBinSide} * kMaxBinSide * kMaxBinSide;
    for (const auto& b : boxes_)
      if (b.weight > 0) smallest = std::min<long>(smallest, b.size.volume());
  }
  return static_cast<int>((bin.volume() + smallest - 1) / smallest);
}

namespace {

// Fewest and most parts of lo..hi a length splits into (0 when it cannot be split).
int min_parts(int len, int lo, int hi) {
  for (int k = 1; k * lo <= len; ++k)
    if (len <= k * hi) return k;
  return 0;
}
int max_parts(int len, int lo, int hi) {
  for (int k = len / lo; k >= 1; --k)
    if (len <= k * hi) return k;
  return 0;
}
// Grid cuts reach both: the product over the axes of the fewest (most) parts.
int min_pieces(const CutPiece& p, int lo, int hi) {
  return min_parts(p.dx, lo, hi) * min_parts(p.dy, lo, hi) * min_parts(p.dz, lo, hi);
}
int max_pieces(const CutPiece& p, int lo, int hi) {
  return max_parts(p.dx, lo, hi) * max_parts(p.dy, lo, hi) * max_parts(p.dz, lo, hi);
}

// Number of ways to write len as an ordered sum of n parts of lo..hi.
double compositions(int len, int n, int lo, int hi) {
  std::vector<double> ways(static_cast<size_t>(len) + 1, 0.0), next;
  ways[0] = 1;
  for (int k = 0; k < n; ++k) {
    next.assign(ways.size(), 0.0);
    for (int s = 0; s <= len; ++s)
      if (ways[static_cast<size_t>(s)] > 0)
        for (int p = lo; p <= hi && s + p <= len; ++p) next[static_cast<size_t>(s + p)] += ways[static_cast<size_t>(s)];
    ways.swap(next);
  }
  return ways[static_cast<size_t>(len)];
}

// A uniformly drawn ordered split of len into n parts of lo..hi (compositions(len, n) > 0).
std::vector<int> draw_composition(int len, int n, int lo, int hi, Rng& rng) {
  std::vector<int> parts;
  for (int k = n; k > 0; --k) {
    std::vector<double> w;
    for (int p = lo; p <= hi; ++p) w.push_back(p <= len ? compositions(len - p, k - 1, lo, hi) : 0.0);
    const int p = lo + static_cast<int>(weighted_pick(w, rng));
    parts.push_back(p);
    len -= p;
  }
  return parts;
}

// Grid cuts: (nx, ny, nz) drawn uniformly among the splits of count_ whose axes can each be cut
// into that many parts, then each axis's parts uniformly among its compositions.
std::vector<CutPiece> grid_fill(const Bin& bin, int count, SideRange r, Rng& rng) {
  std::vector<std::array<int, 3>> shapes;
  for (int nx = 1; nx <= count; ++nx)
    for (int ny = 1; nx * ny <= count; ++ny)
      if (count % (nx * ny) == 0) {
        const int nz = count / (nx * ny);
        if (compositions(bin.X, nx, r.lo, r.hi) > 0 && compositions(bin.Y, ny, r.lo, r.hi) > 0 &&
            compositions(bin.Z, nz, r.lo, r.hi) > 0)
          shapes.push_back({nx, ny, nz});
      }
  if (shapes.empty()) return {};
  const auto n = shapes[rng.below(shapes.size())];
  const int sides[3] = {bin.X, bin.Y, bin.Z};
  std::vector<int> parts[3];
  for (int a = 0; a < 3; ++a) parts[a] = draw_composition(sides[a], n[static_cast<size_t>(a)], r.lo, r.hi, rng);
  std::vector<CutPiece> pieces;
  for (int i = 0, x = 0; i < n[0]; x += parts[0][static_cast<size_t>(i)], ++i)
    for (int j = 0, y = 0; j < n[1]; y += parts[1][static_cast<size_t>(j)], ++j)
      for (int k = 0, z = 0; k < n[2]; z += parts[2][static_cast<size_t>(k)], ++k)
        pieces.push_back(CutPiece{x, y, z, parts[0][static_cast<size_t>(i)], parts[1][static_cast<size_t>(j)],
                                  parts[2][static_cast<size_t>(k)], false});
  return pieces;
}

}  // namespace

std::vector<CutPiece> ItemDistribution::perfect_fill(const Bin& bin, Rng& rng) const {
  const SideRange r = range(0, bin);
  if (count_ == 0) return cut_bin(bin, r.lo, r.hi, rng);  // the built-in CUT process
  if (cuts_ == Cuts::Grid) {
    std::vector<CutPiece> pieces = grid_fill(bin, count_, r, rng);
    if (!pieces.empty()) return pieces;
    throw InputError("items '" + label() + "': bin " + to_string(bin) + " has no grid of exactly " +
                     std::to_string(count_) + " blocks with sides " + std::to_string(r.lo) + ".." +
                     std::to_string(r.hi) + " ('count' or 'sides')");
  }
  // Exactly count_ pieces: cut a uniformly drawn (piece, axis, position) among the cuts after
  // which count_ pieces stay within reach (between the fewest and the most pieces the parts can
  // still be cut into), until every side is <= hi and there are count_ pieces. Mostly the first
  // try succeeds; a dead end (the reach is only bounds) starts over.
  const CutPiece whole{0, 0, 0, bin.X, bin.Y, bin.Z, false};
  if (min_pieces(whole, r.lo, r.hi) > 0 && min_pieces(whole, r.lo, r.hi) <= count_ &&
      count_ <= max_pieces(whole, r.lo, r.hi)) {
    struct Cut {
      size_t piece;
      int axis, at;
    };
    std::vector<Cut> cuts;
    for (int attempt = 0; attempt < kMaxPerfectFillTries; ++attempt) {
      std::vector<CutPiece> pieces{whole};
      int lo_sum = min_pieces(whole, r.lo, r.hi), hi_sum = max_pieces(whole, r.lo, r.hi);
      while (static_cast<int>(pieces.size()) < count_) {
        cuts.clear();
        for (size_t i = 0; i < pieces.size(); ++i) {
          const int ext[3] = {pieces[i].dx, pieces[i].dy, pieces[i].dz};
          const int lo_i = min_pieces(pieces[i], r.lo, r.hi), hi_i = max_pieces(pieces[i], r.lo, r.hi);
          for (int a = 0; a < 3; ++a)
            for (int c = r.lo; c <= ext[a] - r.lo; ++c) {
              if (!decomposable(c, r.lo, r.hi) || !decomposable(ext[a] - c, r.lo, r.hi)) continue;
              const auto [p, q] = split_piece(pieces[i], a, c);
              const int lo_new = lo_sum - lo_i + min_pieces(p, r.lo, r.hi) + min_pieces(q, r.lo, r.hi);
              const int hi_new = hi_sum - hi_i + max_pieces(p, r.lo, r.hi) + max_pieces(q, r.lo, r.hi);
              if (lo_new <= count_ && count_ <= hi_new) cuts.push_back({i, a, c});
            }
        }
        if (cuts.empty()) break;
        const Cut cut = cuts[rng.below(cuts.size())];
        const auto [p, q] = split_piece(pieces[cut.piece], cut.axis, cut.at);
        lo_sum += min_pieces(p, r.lo, r.hi) + min_pieces(q, r.lo, r.hi) - min_pieces(pieces[cut.piece], r.lo, r.hi);
        hi_sum += max_pieces(p, r.lo, r.hi) + max_pieces(q, r.lo, r.hi) - max_pieces(pieces[cut.piece], r.lo, r.hi);
        pieces[cut.piece] = p;
        pieces.push_back(q);
      }
      bool sides_ok = static_cast<int>(pieces.size()) == count_;
      for (const auto& p : pieces) sides_ok = sides_ok && std::max({p.dx, p.dy, p.dz}) <= r.hi;
      if (sides_ok) return pieces;
    }
  }
  throw InputError("items '" + label() + "': bin " + to_string(bin) + " cannot be cut into exactly " +
                   std::to_string(count_) + " blocks with sides " + std::to_string(r.lo) + ".." +
                   std::to_string(r.hi) + " ('count' or 'sides')");
}

const ItemDistribution& ItemDistribution::pick_part(Rng& rng) const {
  return parts_[weights_.empty() ? rng.below(parts_.size()) : weighted_pick(weights_, rng)];
}

std::vector<Block> ItemDistribution::sequence(const Bin& bin, uint64_t seed) const {
  validate_bin(bin);
  Rng rng(seed);
  std::vector<Block> seq;
  switch (kind_) {
    case Kind::Uniform: {
      const SideRange rx = range(0, bin), ry = range(1, bin), rz = range(2, bin);
      seq.resize(static_cast<size_t>(sequence_length(bin)));
      for (auto& b : seq) {
        b.x = rng.uniform_int(rx.lo, rx.hi);
        b.y = rng.uniform_int(ry.lo, ry.hi);
        b.z = rng.uniform_int(rz.lo, rz.hi);
      }
      return seq;
    }
    case Kind::Catalogue: {
      std::vector<double> w;
      for (const auto& b : boxes_) w.push_back(b.weight);
      seq.resize(static_cast<size_t>(sequence_length(bin)));
      for (auto& b : seq) b = boxes_[weighted_pick(w, rng)].size;
      return seq;
    }
    case Kind::PerfectFill: {
      std::vector<CutPiece> pieces = perfect_fill(bin, rng);
      if (order_ == FillOrder::BottomUp) {
        order_bottom_up(pieces, swap_xy_, rng);
      } else if (order_ == FillOrder::Stacking) {
        order_stacking(bin, pieces, swap_xy_, rng);
      } else {
        for (size_t i = pieces.size(); i > 1; --i) std::swap(pieces[i - 1], pieces[rng.below(i)]);
        if (swap_xy_)
          for (auto& p : pieces) p.swapped = rng.coin();
      }
      for (const auto& p : pieces) seq.push_back(p.block());
      return seq;
    }
    case Kind::Mixture: {
      const ItemDistribution& part = pick_part(rng);
      return part.sequence(bin, rng.next());
    }
  }
  return seq;
}

SequenceSet ItemDistribution::sequences(const Bin& bin, int count, uint64_t seed) const {
  if (count < 1) throw InputError("count = " + std::to_string(count) + ": expected a positive integer");
  SequenceSet set;
  set.reserve(static_cast<size_t>(count));
  for (int i = 0; i < count; ++i) set.push_back(sequence(bin, sequence_seed(seed, static_cast<uint64_t>(i))));
  return set;
}

std::vector<Block> ItemDistribution::future(const Bin& bin, uint64_t seed, size_t seen) const {
  if (kind_ == Kind::Mixture) {
    Rng rng(seed);
    const ItemDistribution& part = pick_part(rng);
    return part.future(bin, rng.next(), seen);
  }
  std::vector<Block> s = sequence(bin, seed);
  // A perfect fill's length is part of what is known: the future is what a fresh sequence still
  // holds after as many blocks.
  if (kind_ == Kind::PerfectFill) s.erase(s.begin(), s.begin() + static_cast<long>(std::min(seen, s.size())));
  return s;
}

bool ItemDistribution::contains(const Block& block, const Bin& bin) const {
  auto in = [](int v, const SideRange& r) { return v >= r.lo && v <= r.hi; };
  switch (kind_) {
    case Kind::Uniform: {
      const SideRange rx = range(0, bin), ry = range(1, bin), rz = range(2, bin);
      return in(block.z, rz) && ((in(block.x, rx) && in(block.y, ry)) || (in(block.y, rx) && in(block.x, ry)));
    }
    case Kind::Catalogue:
      for (const auto& b : boxes_)
        if (b.weight > 0 && b.size.z == block.z &&
            ((b.size.x == block.x && b.size.y == block.y) || (b.size.x == block.y && b.size.y == block.x)))
          return true;
      return false;
    case Kind::PerfectFill: {
      const SideRange r = range(0, bin);
      return in(block.x, r) && in(block.y, r) && in(block.z, r);
    }
    case Kind::Mixture:
      for (const auto& p : parts_)
        if (p.contains(block, bin)) return true;
      return false;
  }
  return false;
}

int ItemDistribution::largest_side(const Bin& bin) const {
  int m = 0;
  switch (kind_) {
    case Kind::Uniform:
      for (int a = 0; a < 3; ++a) m = std::max(m, range(a, bin).hi);
      break;
    case Kind::Catalogue:
      for (const auto& b : boxes_) m = std::max({m, b.size.x, b.size.y, b.size.z});
      break;
    case Kind::PerfectFill:
      m = std::min(range(0, bin).hi, std::max({bin.X, bin.Y, bin.Z}));
      break;
    case Kind::Mixture:
      for (const auto& p : parts_) m = std::max(m, p.largest_side(bin));
      break;
  }
  return m;
}

void ItemDistribution::validate_for(const Bin& bin, int num_orientations) const {
  validate_bin(bin);
  validate_orientations(num_orientations);
  const std::string where = "items '" + label() + "': ";
  auto must_fit = [&](const Block& b, const std::string& what) {
    if (!fits(b, bin, num_orientations))
      throw InputError(where + what + " " + block_text(b) + " does not fit bin " + to_string(bin) + " in any of its " +
                       std::to_string(num_orientations) + " allowed orientation" + (num_orientations > 1 ? "s" : ""));
  };
  switch (kind_) {
    case Kind::Uniform:
      must_fit(Block{range(0, bin).hi, range(1, bin).hi, range(2, bin).hi}, "'sides': the largest block");
      break;
    case Kind::Catalogue:
      for (size_t i = 0; i < boxes_.size(); ++i)
        must_fit(boxes_[i].size, "'boxes[" + std::to_string(i) + "].size'");
      break;
    case Kind::PerfectFill: {
      const SideRange r = range(0, bin);
      const int bx = std::min(r.hi, bin.X), by = std::min(r.hi, bin.Y);
      const int side = swap_xy_ ? std::max(bx, by) : 0;
      must_fit(Block{std::max(bx, side), std::max(by, side), std::min(r.hi, bin.Z)},
               std::string("'sides'") + (swap_xy_ ? " (with 'swap_xy')" : "") + ": the largest block");
      Rng rng(0);
      (void)perfect_fill(bin, rng);  // the bin can be cut as asked
      break;
    }
    case Kind::Mixture:
      for (const auto& p : parts_) p.validate_for(bin, num_orientations);
      break;
  }
}

}  // namespace grevit::bpp
