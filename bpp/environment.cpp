#include "bpp/environment.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>

namespace grevit::bpp {

void validate_bin(const Bin& bin) {
  const int sides[3] = {bin.X, bin.Y, bin.Z};
  const char* names[3] = {"X", "Y", "Z"};
  for (int i = 0; i < 3; ++i) {
    if (sides[i] < 1 || sides[i] > kMaxBinSide) {
      throw InputError("bin side " + std::string(names[i]) + " = " + std::to_string(sides[i]) +
                       ": expected an integer in 1.." + std::to_string(kMaxBinSide));
    }
  }
}

Bin parse_bin(const std::string& text) {
  int v[3];
  size_t pos = 0;
  for (int i = 0; i < 3; ++i) {
    const size_t end = text.find(',', pos);
    const std::string part = text.substr(pos, end == std::string::npos ? std::string::npos : end - pos);
    const bool last = (i == 2);
    if ((end == std::string::npos) != last || part.empty() || part.size() > 9 ||
        part.find_first_not_of("0123456789") != std::string::npos) {
      throw InputError("bin '" + text + "': expected three positive integers X,Y,Z, e.g. 10,10,10");
    }
    v[i] = std::stoi(part);
    pos = end + 1;
  }
  Bin bin{v[0], v[1], v[2]};
  validate_bin(bin);
  return bin;
}

std::string to_string(const Bin& bin) {
  return std::to_string(bin.X) + "x" + std::to_string(bin.Y) + "x" + std::to_string(bin.Z);
}

void throw_bad_orientation(int o) {
  throw std::invalid_argument("orientation " + std::to_string(o) + ": expected 0..5");
}

bool orientation_offered(const Block& block, int o, int num_orientations) {
  if (o < 0 || o >= num_orientations || o >= kNumOrientations) return false;
  const Dims d = oriented(block, o);
  for (int p = 0; p < o; ++p) {
    if (oriented(block, p) == d) return false;
  }
  return true;
}

void validate_orientations(int num_orientations) {
  if (num_orientations != 1 && num_orientations != 2 && num_orientations != 6) {
    throw InputError("orientations = " + std::to_string(num_orientations) +
                     ": expected 1 (as the block arrives), 2 (turned about z) or 6");
  }
}

long State::height_sum() const {
  long s = 0;
  for (int i = 0; i < bin.cells(); ++i) s += h[i];
  return s;
}

bool support_rule(int supported, int cells, int corners) {
  // s > 0.95  <=>  20*sup > 19*n ;  s > 0.85  <=>  20*sup > 17*n ;  s > 0.5  <=>  2*sup > n.
  if (20 * supported > 19 * cells) return true;
  if (corners >= 3 && 20 * supported > 17 * cells) return true;
  if (corners == 4 && 2 * supported > cells) return true;
  return false;
}

PlacementCheck evaluate_placement(const State& state, const Dims& d, int x, int y) {
  PlacementCheck c;
  const Bin& bin = state.bin;
  if (d.w < 1 || d.l < 1 || d.h < 1 || x < 0 || y < 0 || x + d.w > bin.X || y + d.l > bin.Y) return c;
  c.inside = true;
  int z = 0;
  for (int i = x; i < x + d.w; ++i)
    for (int j = y; j < y + d.l; ++j) z = std::max(z, state.height(i, j));
  c.z = z;
  c.cells = d.w * d.l;
  for (int i = x; i < x + d.w; ++i)
    for (int j = y; j < y + d.l; ++j) c.supported += (state.height(i, j) == z);
  const int xs[4] = {x, x + d.w - 1, x, x + d.w - 1};
  const int ys[4] = {y, y, y + d.l - 1, y + d.l - 1};
  for (int k = 0; k < 4; ++k) c.corners += (state.height(xs[k], ys[k]) == z);
  c.support = static_cast<double>(c.supported) / c.cells;
  c.fits_height = z + d.h <= bin.Z;
  c.stable = support_rule(c.supported, c.cells, c.corners);
  c.feasible = c.fits_height && c.stable;
  return c;
}

PlacementCheck evaluate_placement(const State& state, const Block& block, int o, int x, int y) {
  return evaluate_placement(state, oriented(block, o), x, y);
}

namespace {

// Minimum number of supported cells for a footprint of n cells given k supported corners.
inline int min_support(int n, int k) {
  if (k == 4) return n / 2 + 1;
  if (k == 3) return (17 * n) / 20 + 1;
  return (19 * n) / 20 + 1;
}

}  // namespace

namespace {

// The feasibility scan behind feasibility_mask and any_feasible_action: one code path, so that an
// environment deciding its episode's end without a mask decides exactly as its mask would.
// kFirstOnly: return the first feasible action found (-1 when there is none), writing nothing.
// That scan runs from the far corner (x and y descending): policies fill from the origin corner
// (HM and DBL break ties by smaller x + y), so a placement found there stays feasible longer as
// the end-of-episode test's witness (Environment::has_feasible_action).
template <bool kFirstOnly>
int scan_placements(const State& state, const Block& block, int num_orientations, uint8_t* mask, uint8_t* z_out) {
  const Bin& bin = state.bin;
  const int X = bin.X, Y = bin.Y, Z = bin.Z;
  const int XY = X * Y;
  if constexpr (!kFirstOnly) {
    std::memset(mask, 0, static_cast<size_t>(kNumOrientations) * XY);
    if (z_out) std::memset(z_out, 0, static_cast<size_t>(kNumOrientations) * XY);
  }
  const uint8_t* H = state.h.data();

  // rowmax[x][y] = max H[x][y .. y+l-1]  (stride kMaxBinSide), cached for the last l. Its rows
  // are computed as the scan reaches them (bit x of rows_ready): the same work for a whole mask,
  // and a first-only scan that stops early never computes the rest.
  static_assert(kMaxBinSide <= 64, "rows_ready holds one bit per row");
  alignas(64) uint8_t rowmax[kMaxCells];
  alignas(64) uint8_t winmax[kMaxBinSide];
  int cached_l = -1;
  uint64_t rows_ready = 0;
  int count = 0;

  for (int o = 0; o < kNumOrientations && o < num_orientations; ++o) {
    if (!orientation_offered(block, o, num_orientations)) continue;
    const Dims d = oriented(block, o);
    const int w = d.w, l = d.l, h = d.h;
    if (w < 1 || l < 1 || h < 1 || w > X || l > Y || h > Z) continue;
    const int nx = X - w + 1, ny = Y - l + 1;
    if (l != cached_l) {
      cached_l = l;
      rows_ready = 0;
    }
    auto compute_rows = [&](int x) {  // rows x .. x + w - 1 of rowmax
      for (int r = x; r < x + w; ++r) {
        if (rows_ready >> r & 1) continue;
        const uint8_t* row = H + r * Y;
        uint8_t* out = rowmax + r * kMaxBinSide;
        for (int y = 0; y < ny; ++y) out[y] = row[y];
        for (int j = 1; j < l; ++j)
          for (int y = 0; y < ny; ++y) out[y] = std::max(out[y], row[y + j]);
        rows_ready |= uint64_t{1} << r;
      }
    };
    const int n = w * l;
    const int zmax = Z - h;
    const int need4 = min_support(n, 4), need3 = min_support(n, 3), need_any = min_support(n, 0);
    uint8_t* mo = kFirstOnly ? nullptr : mask + o * XY;
    uint8_t* zo = z_out && !kFirstOnly ? z_out + o * XY : nullptr;
    for (int xi = 0; xi < nx; ++xi) {
      const int x = kFirstOnly ? nx - 1 - xi : xi;
      compute_rows(x);
      for (int y = 0; y < ny; ++y) winmax[y] = rowmax[x * kMaxBinSide + y];
      for (int i = 1; i < w; ++i) {
        const uint8_t* r = rowmax + (x + i) * kMaxBinSide;
        for (int y = 0; y < ny; ++y) winmax[y] = std::max(winmax[y], r[y]);
      }
      if (zo) std::memcpy(zo + x * Y, winmax, static_cast<size_t>(ny));
      const uint8_t* top = H + x * Y;
      const uint8_t* bottom = H + (x + w - 1) * Y;
      for (int yi = 0; yi < ny; ++yi) {
        const int y = kFirstOnly ? ny - 1 - yi : yi;
        const int z = winmax[y];
        if (z > zmax) continue;
        const int k = (top[y] == z) + (bottom[y] == z) + (top[y + l - 1] == z) + (bottom[y + l - 1] == z);
        const int need = k == 4 ? need4 : (k == 3 ? need3 : need_any);
        if (need > n) continue;
        int budget = n - need;  // unsupported cells still allowed
        bool ok = true;
        for (int i = 0; i < w && ok; ++i) {
          const uint8_t* r = H + (x + i) * Y + y;
          int u = 0;
          for (int j = 0; j < l; ++j) u += (r[j] != z);
          budget -= u;
          ok = budget >= 0;
        }
        if (ok) {
          if constexpr (kFirstOnly) return encode_action(bin, o, x, y);
          mo[x * Y + y] = 1;
          ++count;
        }
      }
    }
  }
  if constexpr (kFirstOnly) return -1;
  return count;
}

}  // namespace

int feasibility_mask(const State& state, const Block& block, int num_orientations, uint8_t* mask,
                     uint8_t* z_out) {
  return scan_placements<false>(state, block, num_orientations, mask, z_out);
}

int first_feasible_action(const State& state, const Block& block, int num_orientations) {
  return scan_placements<true>(state, block, num_orientations, nullptr, nullptr);
}

bool any_feasible_action(const State& state, const Block& block, int num_orientations) {
  return first_feasible_action(state, block, num_orientations) >= 0;
}

std::vector<uint8_t> feasibility_mask(const State& state, const Block& block, int num_orientations) {
  std::vector<uint8_t> m(static_cast<size_t>(state.bin.num_actions()));
  feasibility_mask(state, block, num_orientations, m.data());
  return m;
}

Placement apply_placement(State& state, const Dims& d, int x, int y) {
  const int Y = state.bin.Y;
  int z = 0;
  for (int i = x; i < x + d.w; ++i)
    for (int j = y; j < y + d.l; ++j) z = std::max(z, static_cast<int>(state.h[i * Y + j]));
  const auto top = static_cast<uint8_t>(z + d.h);
  for (int i = x; i < x + d.w; ++i)
    for (int j = y; j < y + d.l; ++j) state.h[i * Y + j] = top;
  Placement p;
  p.x = x;
  p.y = y;
  p.z = z;
  p.dx = d.w;
  p.dy = d.l;
  p.dz = d.h;
  return p;
}

Placement apply_action(State& state, const Block& block, int action, int num_orientations) {
  if (action < 0 || action >= state.bin.num_actions()) {
    throw std::invalid_argument("action " + std::to_string(action) + ": expected 0.." +
                                std::to_string(state.bin.num_actions() - 1));
  }
  const Action a = decode_action(state.bin, action);
  if (!orientation_offered(block, a.o, num_orientations)) {
    throw std::invalid_argument("action " + std::to_string(action) + ": orientation " + std::to_string(a.o) +
                                " is not offered for this block");
  }
  const Dims d = oriented(block, a.o);
  if (!evaluate_placement(state, d, a.x, a.y).feasible) {
    throw std::invalid_argument("action " + std::to_string(action) + " is not feasible");
  }
  Placement p = apply_placement(state, d, a.x, a.y);
  p.orientation = a.o;
  p.action = action;
  return p;
}

Environment::Environment(const Bin& bin, int num_orientations)
    : state_(bin), num_orientations_(num_orientations) {
  validate_orientations(num_orientations);
  mask_.assign(static_cast<size_t>(bin.num_actions()), 0);
}

void Environment::reset(std::vector<Block> sequence) {
  sequence_ = std::move(sequence);
  placements_.clear();
  state_.h.fill(0);
  placed_volume_ = 0;
  refresh();
}

const Block& Environment::current_block() const {
  if (placements_.size() >= sequence_.size()) throw std::logic_error("Environment: sequence exhausted");
  return sequence_[placements_.size()];
}

void Environment::refresh() {
  mask_stale_ = false;
  if (placements_.size() >= sequence_.size()) {
    std::fill(mask_.begin(), mask_.end(), 0);
    num_feasible_ = 0;
    done_ = true;
    return;
  }
  const Block& b = sequence_[placements_.size()];
  if (mask_on_demand_) {
    mask_stale_ = true;
    done_ = !has_feasible_action(b);
    return;
  }
  num_feasible_ = feasibility_mask(state_, b, num_orientations_, mask_.data());
  done_ = num_feasible_ == 0;
}

bool Environment::has_feasible_action(const Block& b) {
  // A witness is only a guess: it is checked by the rule itself, so the answer is the scan's.
  Witness& w = witnesses_[(static_cast<unsigned>(b.x) * 31u + static_cast<unsigned>(b.y) * 7u +
                           static_cast<unsigned>(b.z)) % witnesses_.size()];
  if (w.action >= 0 && w.block == b) {
    const Action a = decode_action(state_.bin, w.action);
    if (evaluate_placement(state_, b, a.o, a.x, a.y).feasible) return true;
  }
  const int found = first_feasible_action(state_, b, num_orientations_);
  if (found < 0) return false;
  w.block = b;
  w.action = found;
  return true;
}

void Environment::set_mask_on_demand(bool on) {
  mask_on_demand_ = on;
  witnesses_.assign(on ? kWitnesses : 0, Witness{});
  if (!on) ensure_mask();
}

void Environment::ensure_mask() const {
  if (!mask_stale_) return;
  num_feasible_ = feasibility_mask(state_, sequence_[placements_.size()], num_orientations_, mask_.data());
  mask_stale_ = false;
}

bool Environment::action_feasible(int action) const {
  if (done_ || action < 0 || action >= num_actions()) return false;
  if (!mask_stale_) return mask_[static_cast<size_t>(action)] != 0;
  // One placement, by the rule the mask applies (duplicate orientations are not offered).
  const Block& b = sequence_[placements_.size()];
  const Action a = decode_action(state_.bin, action);
  return orientation_offered(b, a.o, num_orientations_) && evaluate_placement(state_, b, a.o, a.x, a.y).feasible;
}

double Environment::step(int action) {
  if (done_) throw std::logic_error("Environment::step called on a finished episode");
  if (!action_feasible(action)) {
    throw std::invalid_argument("Environment::step: action " + std::to_string(action) + " is not feasible");
  }
  const Block& b = sequence_[placements_.size()];
  const Action a = decode_action(state_.bin, action);
  Placement p = apply_placement(state_, oriented(b, a.o), a.x, a.y);
  p.orientation = a.o;
  p.action = action;
  placements_.push_back(p);
  placed_volume_ += b.volume();
  refresh();
  return static_cast<double>(b.volume()) / state_.bin.volume();
}

}  // namespace grevit::bpp
