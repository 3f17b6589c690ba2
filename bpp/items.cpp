#include "bpp/items.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <queue>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <tuple>
#include <string_view>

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

// Where a value sits in the file ("of[2].sides.x"), as a chain of the readers' frames: built
// into text only for a message, so reading costs nothing per level (paths copied into every
// level grew quadratically with the nesting).
struct Path {
  const Path* up = nullptr;
  std::string_view key;  // a field of the object above, or
  long index = -1;       // an element of the array above
  Path field(std::string_view k) const { return Path{this, k, -1}; }
  Path at(size_t i) const { return Path{this, {}, static_cast<long>(i)}; }
  std::string text() const {
    std::vector<const Path*> chain;
    for (const Path* p = this; p && p->up; p = p->up) chain.push_back(p);
    std::string out;
    for (auto it = chain.rbegin(); it != chain.rend(); ++it) {
      // Appended piece by piece: g++ 12 warns (-Wrestrict, falsely) on "[" + to_string(i) + "]".
      if ((*it)->index >= 0) {
        out += '[';
        out += std::to_string((*it)->index);
        out += ']';
      } else {
        if (!out.empty()) out += '.';
        out += (*it)->key;
      }
    }
    return out;
  }
};

// At most the first `shown` bytes of a text (cut on a character boundary): a message quotes what
// it refuses, never a whole megabyte of it.
std::string clipped(const std::string& text, size_t shown = 60) {
  if (text.size() <= shown) return text;
  size_t n = shown;
  while (n > 0 && (static_cast<unsigned char>(text[n]) & 0xC0) == 0x80) --n;  // not inside a UTF-8 sequence
  return text.substr(0, n) + "... (" + std::to_string(text.size()) + " bytes)";
}
// A value as a message shows it (the parser's depth limit keeps dump()'s recursion shallow).
std::string shown(const json& v) { return clipped(v.dump(-1, ' ', false, json::error_handler_t::replace)); }

// The JSON reader: every error names the source, the field's path and what was expected.
class Reader {
 public:
  explicit Reader(std::string source) : source_(std::move(source)) {}

  [[noreturn]] void fail(const Path& path, const std::string& what) const {
    const std::string where = path.text();
    throw InputError(source_ + ": " + (where.empty() ? std::string() : "'" + clipped(where, 200) + "': ") + what);
  }

  int integer(const json& v, const Path& path, int lo, int hi) const {
    if (!v.is_number_integer())
      fail(path, "expected an integer in " + std::to_string(lo) + ".." + std::to_string(hi) + ", got " + shown(v));
    const auto x = v.get<int64_t>();
    if (x < lo || x > hi)
      fail(path, "expected an integer in " + std::to_string(lo) + ".." + std::to_string(hi) + ", got " +
                     std::to_string(x));
    return static_cast<int>(x);
  }

  double weight(const json& v, const Path& path) const {
    if (!v.is_number() || !std::isfinite(v.get<double>()) || v.get<double>() < 0)
      fail(path, "expected a non-negative number, got " + shown(v));
    return v.get<double>();
  }

  // "density": [lo, hi] with 0 <= lo <= hi and hi > 0, or one positive number (lo = hi).
  std::pair<double, double> density_range(const json& v, const Path& path) const {
    const auto number = [&](const json& x) { return x.is_number() && std::isfinite(x.get<double>()); };
    if (number(v) && v.get<double>() > 0) return {v.get<double>(), v.get<double>()};
    if (!v.is_array() || v.size() != 2 || !number(v[0]) || !number(v[1]) || !(v[0].get<double>() >= 0) ||
        !(v[1].get<double>() >= v[0].get<double>()) || !(v[1].get<double>() > 0))
      fail(path, "expected [lo, hi] with 0 <= lo <= hi and hi > 0 (densities drawn in (lo, hi]) or a positive number, got " +
                     shown(v));
    return {v[0].get<double>(), v[1].get<double>()};
  }

  SideRange range(const json& v, const Path& path) const {
    if (!v.is_array() || v.size() != 2)
      fail(path, "expected [lo, hi] with 1 <= lo <= hi <= " + std::to_string(kMaxBlockSide) + ", got " + shown(v));
    SideRange r{integer(v[0], path.at(0), 1, kMaxBlockSide), integer(v[1], path.at(1), 1, kMaxBlockSide)};
    if (r.lo > r.hi) fail(path, "lo " + std::to_string(r.lo) + " is above hi " + std::to_string(r.hi));
    return r;
  }

  // "side_fractions": [lo, hi] with 0 < lo <= hi <= 1.
  std::pair<double, double> fraction_range(const json& v, const Path& path) const {
    const auto fraction = [&](const json& x, const Path& p) {
      if (!x.is_number() || !std::isfinite(x.get<double>()) || !(x.get<double>() > 0) || !(x.get<double>() <= 1))
        fail(p, "expected a fraction of the bin side in (0, 1], got " + shown(x));
      return x.get<double>();
    };
    if (!v.is_array() || v.size() != 2)
      fail(path, "expected [lo, hi], fractions of the bin side with 0 < lo <= hi <= 1, got " + shown(v));
    const double lo = fraction(v[0], path.at(0)), hi = fraction(v[1], path.at(1));
    if (lo > hi) fail(path, "lo " + shown(v[0]) + " is above hi " + shown(v[1]));
    return {lo, hi};
  }

  void only_keys(const json& v, const Path& path, const std::vector<std::string>& allowed) const {
    for (auto it = v.begin(); it != v.end(); ++it) {
      if (std::find(allowed.begin(), allowed.end(), it.key()) != allowed.end()) continue;
      std::string list;
      for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
      fail(path.field(it.key()), "unknown field; expected one of " + list);
    }
  }

  const std::string& source() const { return source_; }

 private:
  std::string source_;
};

// JSON nesting an items file may have: two levels per mixture, so 30 mixtures deep. Deeper text
// is refused while it is parsed, before anything recursive (this reader, dump(), a message) sees it.
constexpr size_t kMaxDepth = 64;

// nlohmann's DOM builder, refusing what it would take silently: nesting beyond kMaxDepth, and a
// key twice in one object (JSON readers disagree on which one counts).
class StrictDom : public nlohmann::detail::json_sax_dom_parser<json> {
  using Base = nlohmann::detail::json_sax_dom_parser<json>;

 public:
  StrictDom(json& out, const std::string& source) : Base(out), source_(source) {}

  bool null() { return value() && Base::null(); }
  bool boolean(bool v) { return value() && Base::boolean(v); }
  bool number_integer(json::number_integer_t v) { return value() && Base::number_integer(v); }
  bool number_unsigned(json::number_unsigned_t v) { return value() && Base::number_unsigned(v); }
  bool number_float(json::number_float_t v, const json::string_t& s) { return value() && Base::number_float(v, s); }
  bool string(json::string_t& v) { return value() && Base::string(v); }
  bool binary(json::binary_t& v) { return value() && Base::binary(v); }
  bool start_object(size_t n) { return open(true) && Base::start_object(n); }
  bool start_array(size_t n) { return open(false) && Base::start_array(n); }
  bool end_object() {
    frames_.pop_back();
    return Base::end_object();
  }
  bool end_array() {
    frames_.pop_back();
    return Base::end_array();
  }
  bool key(json::string_t& k) {
    Frame& f = frames_.back();
    if (!f.keys.insert(k).second) {
      f.key = k;
      throw InputError(source_ + ": '" + clipped(where(), 200) + "' appears twice in one object; a key may appear once");
    }
    f.key = k;
    return Base::key(k);
  }

 private:
  struct Frame {
    bool object;
    std::set<std::string> keys;
    std::string key;  // the object's current key
    size_t count = 0;  // the array's elements so far
  };
  bool value() {
    if (!frames_.empty() && !frames_.back().object) ++frames_.back().count;
    return true;
  }
  bool open(bool object) {
    value();
    if (frames_.size() >= kMaxDepth)
      throw InputError(source_ + ": '" + clipped(where(), 200) + "': nested deeper than " + std::to_string(kMaxDepth) +
                       " levels (an items file needs two per mixture)");
    frames_.push_back(Frame{object, {}, {}, 0});
    return true;
  }
  // The path of the current value (only for a message).
  std::string where() const {
    std::string out;
    for (const Frame& f : frames_) {
      if (f.object) {
        if (!out.empty()) out += '.';
        out += f.key;
      } else {
        out += '[';
        out += std::to_string(f.count == 0 ? 0 : f.count - 1);
        out += ']';
      }
    }
    return out;
  }
  const std::string& source_;
  std::vector<Frame> frames_;
};

}  // namespace

struct ItemDistributionParser {
  static ItemDistribution node(const json& v, const Reader& r, const Path& path) {
    if (!v.is_object()) r.fail(path, "expected an object {\"kind\": ...}, got " + shown(v));
    if (!v.contains("kind") || !v["kind"].is_string())
      r.fail(path.field("kind"), "missing or not a string: expected uniform, catalogue, perfect-fill or mixture");
    ItemDistribution d;
    const std::string kind = v["kind"].get<std::string>();
    if (v.contains("name")) {
      if (!v["name"].is_string() || v["name"].get<std::string>().size() > 200)
        r.fail(path.field("name"), "expected a string of at most 200 characters");
      d.name_ = v["name"].get<std::string>();
    }
    auto read_sides = [&](bool per_axis_allowed) {
      if (!v.contains("sides")) return;
      const json& s = v["sides"];
      const Path sp = path.field("sides");
      d.has_sides_ = true;
      if (s.is_object() && per_axis_allowed) {
        r.only_keys(s, sp, {"x", "y", "z"});
        const char* axes[3] = {"x", "y", "z"};
        for (int a = 0; a < 3; ++a) {
          if (!s.contains(axes[a])) r.fail(sp, std::string("missing the range of ") + axes[a]);
          d.sides_[a] = r.range(s[axes[a]], sp.field(axes[a]));
        }
      } else {
        const SideRange all = r.range(s, sp);
        for (auto& x : d.sides_) x = all;
      }
    };
    auto read_density = [&] {
      if (!v.contains("density")) return;
      d.has_density_ = true;
      std::tie(d.density_lo_, d.density_hi_) = r.density_range(v["density"], path.field("density"));
    };
    auto read_length = [&] {
      if (v.contains("length")) d.length_ = r.integer(v["length"], path.field("length"), 1, kMaxSequenceLength);
    };
    // A string field's value as a message quotes it.
    auto name_of = [](const json& x) { return clipped(x.is_string() ? x.get<std::string>() : shown(x)); };
    if (kind == "uniform") {
      d.kind_ = ItemDistribution::Kind::Uniform;
      r.only_keys(v, path, {"kind", "name", "sides", "side_fractions", "side_step", "length", "density"});
      read_sides(true);
      if (v.contains("side_fractions")) {
        if (d.has_sides_) r.fail(path.field("side_fractions"), "give either 'sides' (cells) or 'side_fractions', not both");
        d.has_fractions_ = true;
        std::tie(d.fraction_lo_, d.fraction_hi_) = r.fraction_range(v["side_fractions"], path.field("side_fractions"));
      }
      if (v.contains("side_step")) {
        const Path sp = path.field("side_step");
        if (!d.has_fractions_) r.fail(sp, "needs 'side_fractions' (a step is a fraction of the bin side)");
        const json& x = v["side_step"];
        if (!x.is_number() || !std::isfinite(x.get<double>()) || !(x.get<double>() > 0) || !(x.get<double>() <= 1))
          r.fail(sp, "expected a fraction of the bin side in (0, 1], got " + shown(x));
        d.step_fraction_ = x.get<double>();
      }
      read_length();
      read_density();
    } else if (kind == "catalogue") {
      d.kind_ = ItemDistribution::Kind::Catalogue;
      r.only_keys(v, path, {"kind", "name", "boxes", "length", "density"});
      read_density();
      const Path bp = path.field("boxes");
      if (!v.contains("boxes") || !v["boxes"].is_array() || v["boxes"].empty())
        r.fail(bp, "expected a non-empty list of {\"size\": [a, b, c], \"weight\": w}");
      if (v["boxes"].size() > 10000) r.fail(bp, "more than 10000 boxes");
      double total = 0;
      for (size_t i = 0; i < v["boxes"].size(); ++i) {
        const json& b = v["boxes"][i];
        const Path p = bp.at(i), size = p.field("size");
        if (!b.is_object()) r.fail(p, "expected {\"size\": [a, b, c], \"weight\": w}, got " + shown(b));
        r.only_keys(b, p, {"size", "weight", "density"});
        if (!b.contains("size") || !b["size"].is_array() || b["size"].size() != 3)
          r.fail(size, "expected [a, b, c], three sides in 1.." + std::to_string(kMaxBlockSide));
        ItemDistribution::Box box;
        box.size = Block{r.integer(b["size"][0], size.at(0), 1, kMaxBlockSide),
                         r.integer(b["size"][1], size.at(1), 1, kMaxBlockSide),
                         r.integer(b["size"][2], size.at(2), 1, kMaxBlockSide)};
        if (b.contains("weight")) box.weight = r.weight(b["weight"], p.field("weight"));
        if (b.contains("density")) {
          const json& dv = b["density"];
          if (!dv.is_number() || !std::isfinite(dv.get<double>()) || !(dv.get<double>() > 0))
            r.fail(p.field("density"), "expected a positive number, got " + shown(dv));
          box.size.density = dv.get<double>();
          box.has_density = true;
        }
        total += box.weight;
        d.boxes_.push_back(box);
      }
      if (!(total > 0)) r.fail(bp, "every weight is 0: nothing can be drawn");
      read_length();
    } else if (kind == "perfect-fill") {
      d.kind_ = ItemDistribution::Kind::PerfectFill;
      r.only_keys(v, path, {"kind", "name", "sides", "count", "order", "swap_xy", "cuts", "density"});
      read_sides(false);
      read_density();
      if (v.contains("count"))
        d.count_ = r.integer(v["count"], path.field("count"), 1, kMaxBinSide * kMaxBinSide * kMaxBinSide);
      if (v.contains("order")) {
        const json& o = v["order"];
        const std::string name = o.is_string() ? o.get<std::string>() : "";
        if (name == "random") d.order_ = ItemDistribution::FillOrder::Random;
        else if (name == "bottom-up") d.order_ = ItemDistribution::FillOrder::BottomUp;
        else if (name == "stacking") d.order_ = ItemDistribution::FillOrder::Stacking;
        else r.fail(path.field("order"), "'" + name_of(o) + "': expected random, bottom-up (CUT-1) or stacking (CUT-2)");
      }
      if (v.contains("cuts")) {
        const json& c = v["cuts"];
        const std::string name = c.is_string() ? c.get<std::string>() : "";
        if (name == "guillotine") d.cuts_ = ItemDistribution::Cuts::Guillotine;
        else if (name == "grid") d.cuts_ = ItemDistribution::Cuts::Grid;
        else r.fail(path.field("cuts"), "'" + name_of(c) + "': expected guillotine or grid");
        if (d.cuts_ == ItemDistribution::Cuts::Grid && d.count_ == 0)
          r.fail(path.field("cuts"), "grid cuts need 'count' (the number of blocks, nx * ny * nz)");
      }
      if (v.contains("swap_xy")) {
        if (!v["swap_xy"].is_boolean()) r.fail(path.field("swap_xy"), "expected true or false");
        d.swap_xy_ = v["swap_xy"].get<bool>();
      }
    } else if (kind == "mixture") {
      d.kind_ = ItemDistribution::Kind::Mixture;
      r.only_keys(v, path, {"kind", "name", "of", "weights"});
      const Path op = path.field("of");
      if (!v.contains("of") || !v["of"].is_array() || v["of"].empty())
        r.fail(op, "expected a non-empty list of distributions");
      if (v["of"].size() > 100) r.fail(op, "more than 100 distributions");
      for (size_t i = 0; i < v["of"].size(); ++i) d.parts_.push_back(node(v["of"][i], r, op.at(i)));
      if (v.contains("weights")) {
        const Path wp = path.field("weights");
        if (!v["weights"].is_array() || v["weights"].size() != d.parts_.size())
          r.fail(wp, "expected " + std::to_string(d.parts_.size()) + " numbers, one per distribution of 'of'");
        double total = 0;
        for (size_t i = 0; i < d.parts_.size(); ++i) {
          d.weights_.push_back(r.weight(v["weights"][i], wp.at(i)));
          total += d.weights_.back();
        }
        if (!(total > 0)) r.fail(wp, "every weight is 0: nothing can be drawn");
      }
    } else {
      r.fail(path.field("kind"), "'" + clipped(kind) + "': expected uniform, catalogue, perfect-fill or mixture");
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
    if (d.has_fractions_) j["side_fractions"] = {d.fraction_lo_, d.fraction_hi_};
    if (d.step_fraction_ > 0) j["side_step"] = d.step_fraction_;
    if (d.length_ > 0) j["length"] = d.length_;
    if (d.has_density_) j["density"] = {d.density_lo_, d.density_hi_};
    if (d.kind_ == ItemDistribution::Kind::Catalogue) {
      j["boxes"] = json::array();
      for (const auto& b : d.boxes_) {
        json box = {{"size", {b.size.x, b.size.y, b.size.z}}, {"weight", b.weight}};
        if (b.has_density) box["density"] = b.size.density;
        j["boxes"].push_back(box);
      }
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
    StrictDom dom(j, source);
    json::sax_parse(json_text, &dom);
  } catch (const json::exception& e) {  // parse_error, and out_of_range for numbers like 1e99999
    throw InputError(source + ": not valid JSON (" + clipped(e.what(), 300) + ")");
  }
  return ItemDistributionParser::node(j, Reader(source), Path{});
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
  if (has_fractions_) {
    // Within 1e-9 of an integer counts as it: 0.1 * 30 is 3.0000000000000004 in doubles.
    constexpr double kSlack = 1e-9;
    const int side = std::min(bin.X, bin.Y);
    SideRange r{std::max(1, static_cast<int>(std::ceil(fraction_lo_ * side - kSlack))),
                static_cast<int>(std::floor(fraction_hi_ * side + kSlack))};
    const int step = side_step(bin);
    const SideRange cells = r;
    r = SideRange{(r.lo + step - 1) / step * step, r.hi / step * step};  // the multiples of the step in it
    if (r.lo > r.hi) {
      std::ostringstream what;
      what << "items '" << label() << "': 'side_fractions' [" << fraction_lo_ << ", " << fraction_hi_ << "]";
      if (step > 1) what << " with 'side_step' " << step_fraction_;
      what << " holds no whole side on bin " << to_string(bin) << " (smallest floor side " << side << ": sides "
           << cells.lo << ".." << cells.hi;
      if (step > 1) what << ", multiples of " << step;
      what << "); widen the range or use a larger bin";
      throw InputError(what.str());
    }
    return r;
  }
  return SideRange{2, max_block_side(bin)};
}

int ItemDistribution::side_step(const Bin& bin) const {
  if (step_fraction_ <= 0) return 1;
  return std::max(1, static_cast<int>(std::lround(step_fraction_ * std::min(bin.X, bin.Y))));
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

// The cutting of a perfect fill with a count (ItemDistribution::perfect_fill). Scanning every
// piece's cuts for each cut was quadratic in the count (32,768 pieces took minutes); this draws
// the same cuts (numbered piece by piece, axis by axis, position by position, one drawn with
// rng.below of their number) in about linear time:
// - a piece's cuts and what each does to the reach depend only on its extents (cached per extents);
// - the reach only narrows (cutting never lowers the fewest pieces the parts need nor raises the
//   most), so a cut once out of reach stays out: each piece's count of cuts in reach changes only
//   when the reach passes one of its thresholds (kept in two heaps), and a Fenwick tree over the
//   pieces' counts finds the drawn cut.
class ReachableCuts {
 public:
  ReachableCuts(SideRange r, int count) : r_(r), count_(count), tree_(static_cast<size_t>(count) + 1) {}

  std::vector<CutPiece> run(const CutPiece& whole, Rng& rng) {
    pieces_.assign(1, whole);
    slots_.assign(1, Slot{});
    std::fill(tree_.begin(), tree_.end(), 0);
    lo_heap_ = {};
    hi_heap_ = {};
    lo_slack_ = count_ - min_pieces(whole, r_.lo, r_.hi);
    hi_slack_ = max_pieces(whole, r_.lo, r_.hi) - count_;
    recount(0);
    while (static_cast<int>(pieces_.size()) < count_) {
      const int64_t total = prefix(pieces_.size());
      if (total == 0) break;
      int64_t k = static_cast<int64_t>(rng.below(static_cast<uint64_t>(total)));
      const size_t i = find(k);  // k becomes the rank among piece i's cuts in reach
      const Cut* cut = nullptr;
      for (const Cut& c : *slots_[i].cuts)
        if (in_reach(c) && k-- == 0) {
          cut = &c;
          break;
        }
      const auto [p, q] = split_piece(pieces_[i], cut->axis, cut->at);
      lo_slack_ -= cut->lo_gain;
      hi_slack_ -= cut->hi_loss;
      pieces_[i] = p;
      slots_[i].cuts = &cuts_of(p);
      pieces_.push_back(q);
      slots_.push_back(Slot{});
      recount(i);
      recount(pieces_.size() - 1);
      settle(lo_heap_, lo_slack_, &Slot::lo_key);
      settle(hi_heap_, hi_slack_, &Slot::hi_key);
    }
    return pieces_;
  }

 private:
  struct Cut {
    int axis, at;
    int lo_gain, hi_loss;  // how much the fewest pieces grow and the most shrink (both >= 0)
  };
  struct Slot {
    const std::vector<Cut>* cuts = nullptr;
    int64_t in_reach = 0;  // its cuts in reach (the value in the tree)
    int lo_key = 0, hi_key = 0;  // the largest lo_gain / hi_loss among them
  };
  using Heap = std::priority_queue<std::pair<int, size_t>>;  // (key, piece)

  bool in_reach(const Cut& c) const { return c.lo_gain <= lo_slack_ && c.hi_loss <= hi_slack_; }

  const std::vector<Cut>& cuts_of(const CutPiece& piece) {
    auto [it, added] = cache_.try_emplace({piece.dx, piece.dy, piece.dz});
    if (!added) return it->second;
    const int ext[3] = {piece.dx, piece.dy, piece.dz};
    const int lo = min_pieces(piece, r_.lo, r_.hi), hi = max_pieces(piece, r_.lo, r_.hi);
    for (int a = 0; a < 3; ++a)
      for (int c = r_.lo; c <= ext[a] - r_.lo; ++c) {
        if (!decomposable(c, r_.lo, r_.hi) || !decomposable(ext[a] - c, r_.lo, r_.hi)) continue;
        const auto [p, q] = split_piece(piece, a, c);
        it->second.push_back(Cut{a, c, min_pieces(p, r_.lo, r_.hi) + min_pieces(q, r_.lo, r_.hi) - lo,
                                 hi - max_pieces(p, r_.lo, r_.hi) - max_pieces(q, r_.lo, r_.hi)});
      }
    return it->second;
  }

  // Counts piece i's cuts in reach anew, and files its thresholds.
  void recount(size_t i) {
    Slot& s = slots_[i];
    if (!s.cuts) s.cuts = &cuts_of(pieces_[i]);
    int64_t n = 0;
    s.lo_key = s.hi_key = 0;
    for (const Cut& c : *s.cuts)
      if (in_reach(c)) {
        ++n;
        s.lo_key = std::max(s.lo_key, c.lo_gain);
        s.hi_key = std::max(s.hi_key, c.hi_loss);
      }
    add(i, n - s.in_reach);
    s.in_reach = n;
    if (s.lo_key > 0) lo_heap_.push({s.lo_key, i});
    if (s.hi_key > 0) hi_heap_.push({s.hi_key, i});
  }

  // Recounts the pieces whose threshold the slack fell below (entries a recount superseded are
  // skipped: only the piece's current key counts).
  void settle(Heap& heap, int slack, int Slot::*key) {
    while (!heap.empty() && heap.top().first > slack) {
      const auto [k, i] = heap.top();
      heap.pop();
      if (slots_[i].*key == k) recount(i);
    }
  }

  // Fenwick tree over the pieces' counts (1-based).
  void add(size_t i, int64_t d) {
    for (size_t x = i + 1; x < tree_.size(); x += x & (~x + 1)) tree_[x] += d;
  }
  int64_t prefix(size_t n) const {
    int64_t s = 0;
    for (size_t x = n; x > 0; x -= x & (~x + 1)) s += tree_[x];
    return s;
  }
  // The piece holding cut number k (0-based, over all pieces in order); k becomes its number there.
  size_t find(int64_t& k) const {
    size_t pos = 0, step = 1;
    while (step * 2 < tree_.size()) step *= 2;
    for (; step > 0; step /= 2)
      if (pos + step < tree_.size() && tree_[pos + step] <= k) {
        pos += step;
        k -= tree_[pos];
      }
    return pos;  // the 0-based piece index is the 1-based position after the prefix
  }

  SideRange r_;
  int count_;
  std::vector<CutPiece> pieces_;
  std::vector<Slot> slots_;
  std::vector<int64_t> tree_;
  Heap lo_heap_, hi_heap_;
  int lo_slack_ = 0, hi_slack_ = 0;  // count_ - the fewest pieces in reach, the most - count_
  std::map<std::array<int, 3>, std::vector<Cut>> cache_;
};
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
    ReachableCuts search(r, count_);
    for (int attempt = 0; attempt < kMaxPerfectFillTries; ++attempt) {
      std::vector<CutPiece> pieces = search.run(whole, rng);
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
  std::vector<Block> seq = sizes(bin, seed);
  if (has_density_ && kind_ != Kind::Mixture) {
    Rng rng(seed ^ 0xde45117e5eedull);  // a stream of its own: the sizes do not depend on it
    for (Block& b : seq) {
      if (kind_ == Kind::Catalogue && b.density != 0.0) continue;  // the box's own
      // On a grid of 10,000 steps of (lo, hi]: short in a file, and fine enough for any rule.
      const double u = static_cast<double>(1 + rng.below(10000)) / 10000.0;
      b.density = density_lo_ == density_hi_ ? density_lo_ : density_lo_ + (density_hi_ - density_lo_) * u;
    }
  }
  return seq;
}

std::vector<Block> ItemDistribution::sizes(const Bin& bin, uint64_t seed) const {
  validate_bin(bin);
  Rng rng(seed);
  std::vector<Block> seq;
  switch (kind_) {
    case Kind::Uniform: {
      const SideRange rx = range(0, bin), ry = range(1, bin), rz = range(2, bin);
      const int step = side_step(bin);  // 1: the draws are exactly those without a step
      seq.resize(static_cast<size_t>(sequence_length(bin)));
      for (auto& b : seq) {
        b.x = step * rng.uniform_int(rx.lo / step, rx.hi / step);
        b.y = step * rng.uniform_int(ry.lo / step, ry.hi / step);
        b.z = step * rng.uniform_int(rz.lo / step, rz.hi / step);
      }
      return seq;
    }
    case Kind::Catalogue: {
      std::vector<double> w;
      for (const auto& b : boxes_) w.push_back(b.weight);
      seq.resize(static_cast<size_t>(sequence_length(bin)));
      for (auto& b : seq) {
        const Box& box = boxes_[weighted_pick(w, rng)];
        b = box.size;
        if (!box.has_density) b.density = has_density_ ? 0.0 : 1.0;  // 0: drawn by sequence()
      }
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

bool ItemDistribution::draws_densities() const {
  if (has_density_) return true;
  for (const Box& b : boxes_)
    if (b.has_density) return true;
  for (const ItemDistribution& p : parts_)
    if (p.draws_densities()) return true;
  return false;
}

bool ItemDistribution::contains(const Block& block, const Bin& bin) const {
  auto in = [](int v, const SideRange& r) { return v >= r.lo && v <= r.hi; };
  switch (kind_) {
    case Kind::Uniform: {
      const SideRange rx = range(0, bin), ry = range(1, bin), rz = range(2, bin);
      const int step = side_step(bin);
      if (block.x % step != 0 || block.y % step != 0 || block.z % step != 0) return false;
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

int64_t ItemDistribution::max_sequence_length(const Bin& bin) const {
  switch (kind_) {
    case Kind::Uniform:
    case Kind::Catalogue:
      return sequence_length(bin);
    case Kind::PerfectFill: {
      if (count_ > 0) return count_;
      const int64_t lo = range(0, bin).lo;  // every piece has sides >= lo
      return bin.volume() / (lo * lo * lo);
    }
    case Kind::Mixture: {
      int64_t m = 0;
      for (const auto& p : parts_) m = std::max(m, p.max_sequence_length(bin));
      return m;
    }
  }
  return 0;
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
      must_fit(Block{range(0, bin).hi, range(1, bin).hi, range(2, bin).hi},
               has_fractions_ ? "'side_fractions': the largest block" : "'sides': the largest block");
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
