#include "bpp/environment.h"

#include <algorithm>
#include <bit>
#include <cstring>
#include <stdexcept>

namespace grevit::bpp {

namespace {

// Minimum number of supported cells for a footprint of n cells given k supported corners.
inline int min_support(int n, int k) {
  if (k == 4) return n / 2 + 1;
  if (k == 3) return (17 * n) / 20 + 1;
  return (19 * n) / 20 + 1;
}

// Sixteen byte lanes, one per y of a row, with GCC's generic vectors: SSE2 (x86-64's baseline) or
// NEON code, so no run-time dispatch is needed. Comparisons give -1 (true) or 0 per lane.
using U8x16 = uint8_t __attribute__((vector_size(16)));
using I8x16 = int8_t __attribute__((vector_size(16)));

// The lane-wise scan covers bins with Y <= 16 and footprints of at most 120 cells (support counts
// fit a signed byte); lane words are read as little-endian uint64 pairs.
constexpr int kLanes = 16;
constexpr int kMaxLaneFootprint = 120;
constexpr bool kLaneScan = std::endian::native == std::endian::little;

inline U8x16 load_lanes(const uint8_t* p) {
  U8x16 v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline U8x16 max_lanes(U8x16 a, U8x16 b) { return a > b ? a : b; }

// Lane y of `v` (-1 or 0 per byte) as the bytes of two words.
struct LaneBits {
  uint64_t lo, hi;
  explicit LaneBits(I8x16 v) {
    std::memcpy(&lo, &v, 8);
    std::memcpy(&hi, reinterpret_cast<const char*>(&v) + 8, 8);
  }
  bool any() const { return (lo | hi) != 0; }
  int highest() const { return hi ? 8 + (63 - std::countl_zero(hi)) / 8 : (63 - std::countl_zero(lo)) / 8; }
  // The number of set lanes: the byte sum of the 0/1 lanes, gathered in the top byte by one
  // multiply (no popcount instruction in baseline x86-64).
  int count() const {
    constexpr uint64_t kOnes = 0x0101010101010101ull;
    return static_cast<int>((((lo & kOnes) * kOnes) >> 56) + (((hi & kOnes) * kOnes) >> 56));
  }
};

// Sets of row indices (the scan's rows whose window maxima are computed): one word for bins of
// up to 64 rows, the ones the paper and the lane scan serve (kept in a register), two beyond.
struct Rows64 {
  uint64_t word = 0;
  bool has(int r) const { return (word >> r & 1u) != 0; }
  void add(int r) { word |= uint64_t{1} << r; }
  void clear() { word = 0; }
};
struct Rows128 {
  uint64_t words[2] = {0, 0};
  bool has(int r) const { return (words[r >> 6] >> (r & 63) & 1u) != 0; }
  void add(int r) { words[r >> 6] |= uint64_t{1} << (r & 63); }
  void clear() { words[0] = words[1] = 0; }
};
static_assert(kMaxBinSide <= 128, "Rows128 holds 128 rows");

// Lanes 0 .. n-1 set (n <= 16).
inline U8x16 first_lanes(int n) {
  U8x16 index;
  for (int y = 0; y < kLanes; ++y) index[y] = static_cast<uint8_t>(y);
  return index < static_cast<uint8_t>(n);
}

}  // namespace

void validate_bin(const Bin& bin) {
  const int sides[3] = {bin.X, bin.Y, bin.Z};
  const int limits[3] = {kMaxBinSide, kMaxBinSide, kMaxBinHeight};
  const char* names[3] = {"X", "Y", "Z"};
  for (int i = 0; i < 3; ++i) {
    if (sides[i] < 1 || sides[i] > limits[i]) {
      throw InputError("bin side " + std::string(names[i]) + " = " + std::to_string(sides[i]) +
                       ": expected an integer in 1.." + std::to_string(limits[i]));
    }
  }
}

State::State(const Bin& b) : bin(b) {
  validate_bin(b);
  h = Heightmap(b.cells());
  if (b.stability == Stability::Pct) stack = StackingTree(b.cells());
}

void State::clear() {
  std::fill(h.begin(), h.end(), uint8_t{0});
  stack.clear();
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

void validate_orientations(int num_orientations) {
  if (num_orientations != 1 && num_orientations != 2 && num_orientations != 6) {
    throw InputError("orientations = " + std::to_string(num_orientations) +
                     ": expected 1 (as the block arrives), 2 (turned about z) or 6");
  }
}

long State::height_sum() const {
  long s = 0;
  for (int i = 0; i < bin.cells(); ++i) s += h[static_cast<size_t>(i)];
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
  switch (bin.stability) {
    case Stability::Zhao: c.stable = support_rule(c.supported, c.cells, c.corners); break;
    case Stability::None: c.stable = true; break;
    case Stability::Pct:
      c.stable = state.stack.stable(state.h.data(), bin.Y, d.w, d.l, d.h, z, x, y, d.density);
      break;
  }
  c.feasible = c.fits_height && c.stable;
  return c;
}

namespace {

// Whether the bin's rows are read 16 lanes at a time (Y <= 16, little-endian lane words).
bool reads_rows_in_lanes(const Bin& bin) { return kLaneScan && bin.Y <= kLanes; }

// The resting height of d at (x, y) (inside the bin): the max of its footprint. With lanes, one
// 16-byte read per footprint row gives the column maxima, then the first l of them.
inline int resting_height(const State& state, const Dims& d, int x, int y) {
  const int Y = state.bin.Y;
  const uint8_t* H = state.h.data() + x * Y + y;
  int z = 0;
  if (reads_rows_in_lanes(state.bin)) {
    U8x16 m = load_lanes(H);
    for (int i = 1; i < d.w; ++i) m = max_lanes(m, load_lanes(H + i * Y));
    for (int j = 0; j < d.l; ++j) z = std::max(z, static_cast<int>(m[j]));
  } else {
    for (int i = 0; i < d.w; ++i)
      for (int j = 0; j < d.l; ++j) z = std::max(z, static_cast<int>(H[i * Y + j]));
  }
  return z;
}

}  // namespace

int feasible_resting_height(const State& state, const Dims& d, int x, int y) {
  const Bin& bin = state.bin;
  if (d.w < 1 || d.l < 1 || d.h < 1 || x < 0 || y < 0 || x + d.w > bin.X || y + d.l > bin.Y) return -1;
  const int z = resting_height(state, d, x, y);
  if (z + d.h > bin.Z) return -1;
  if (bin.stability == Stability::None) return z;
  if (bin.stability == Stability::Pct)
    return state.stack.stable(state.h.data(), bin.Y, d.w, d.l, d.h, z, x, y, d.density) ? z : -1;
  const int Y = bin.Y;
  const uint8_t* H = state.h.data() + x * Y + y;
  const int n = d.w * d.l;
  int supported = 0;
  if (reads_rows_in_lanes(state.bin)) {
    const U8x16 footprint = first_lanes(d.l), z_lanes = U8x16{} + static_cast<uint8_t>(z);
    for (int i = 0; i < d.w; ++i)
      supported += LaneBits(reinterpret_cast<I8x16>((load_lanes(H + i * Y) == z_lanes) & footprint)).count();
  } else {
    for (int i = 0; i < d.w; ++i)
      for (int j = 0; j < d.l; ++j) supported += (H[i * Y + j] == z);
  }
  const uint8_t* bottom = H + (d.w - 1) * Y;
  const int k = (H[0] == z) + (bottom[0] == z) + (H[d.l - 1] == z) + (bottom[d.l - 1] == z);
  const int need = k == 4 ? min_support(n, 4) : (k == 3 ? min_support(n, 3) : min_support(n, 0));
  return supported >= need ? z : -1;
}

PlacementCheck evaluate_placement(const State& state, const Block& block, int o, int x, int y) {
  return evaluate_placement(state, oriented(block, o), x, y);
}

namespace {

// The feasibility scan behind feasibility_mask and any_feasible_action: one code path, so that an
// environment deciding its episode's end without a mask decides exactly as its mask would.
// kFirstOnly: return the first feasible action found (-1 when there is none), writing nothing.
// That scan runs from the bin's far corner (x and y descending): policies fill from the origin
// corner (HM and DBL break ties by smaller x + y), so it finds a placement sooner there.
//
// Bins with Y <= 16 are scanned a row of positions at a time (all y of one x in byte lanes); the
// others, and footprints over 120 cells, one position at a time. Both give the same answer
// (tests/bpp: Mask.MatchesBruteForceOnRandomStates covers both).
// The scan of the rules other than zhao: resting heights from the same window maxima, then the
// rule's own test of each placement that fits under the bin's height.
template <bool kFirstOnly>
int scan_other_rules(const State& state, const Block& block, int num_orientations, uint8_t* mask, uint8_t* z_out);

template <bool kFirstOnly, typename Rows>
int scan_zhao(const State& state, const Block& block, int num_orientations, uint8_t* mask, uint8_t* z_out);

template <bool kFirstOnly>
int scan_placements(const State& state, const Block& block, int num_orientations, uint8_t* mask, uint8_t* z_out) {
  if constexpr (!kFirstOnly) {  // every rule's scan writes only the feasible placements
    const size_t actions = static_cast<size_t>(kNumOrientations) * static_cast<size_t>(state.bin.cells());
    std::memset(mask, 0, actions);
    if (z_out) std::memset(z_out, 0, actions);
  }
  if (state.bin.stability != Stability::Zhao)
    return scan_other_rules<kFirstOnly>(state, block, num_orientations, mask, z_out);
  if (state.bin.X <= 64) return scan_zhao<kFirstOnly, Rows64>(state, block, num_orientations, mask, z_out);
  return scan_zhao<kFirstOnly, Rows128>(state, block, num_orientations, mask, z_out);
}

template <bool kFirstOnly, typename Rows>
int scan_zhao(const State& state, const Block& block, int num_orientations, uint8_t* mask, uint8_t* z_out) {
  const Bin& bin = state.bin;
  const int X = bin.X, Y = bin.Y, Z = bin.Z;
  const int XY = X * Y;
  const uint8_t* H = state.h.data();
  // A 16-byte read at H + x*Y + j (x < X, j < Y <= 16) ends at most 15 bytes past the last cell,
  // inside the heightmap's padding; its lanes past the row are never used.
  static_assert(Heightmap::kPadding >= kLanes);
  const bool lane_bin = reads_rows_in_lanes(bin);

  // rowmax[x][y] = max H[x][y .. y+l-1]  (stride kMaxBinSide), cached for the last l. Its rows
  // are computed as the scan reaches them (bit x of rows_ready): the same work for a whole mask,
  // and a first-only scan that stops early never computes the rest. The lane scan keeps the same
  // rows as vectors (rowmax_lanes, its own cache).
  alignas(64) uint8_t rowmax[kMaxCells];
  alignas(64) uint8_t winmax[kMaxBinSide];
  U8x16 rowmax_lanes[kMaxBinSide];
  int cached_l = -1, cached_lanes_l = -1;
  Rows rows_ready, lane_rows_ready;
  int count = 0;

  for (int o = 0; o < kNumOrientations && o < num_orientations; ++o) {
    if (!orientation_offered(block, o, num_orientations)) continue;
    const Dims d = oriented(block, o);
    const int w = d.w, l = d.l, h = d.h;
    if (w < 1 || l < 1 || h < 1 || w > X || l > Y || h > Z) continue;
    const int nx = X - w + 1, ny = Y - l + 1;
    const int n = w * l;
    const int zmax = Z - h;
    const int need4 = min_support(n, 4), need3 = min_support(n, 3), need_any = min_support(n, 0);
    uint8_t* mo = kFirstOnly ? nullptr : mask + o * XY;
    uint8_t* zo = z_out && !kFirstOnly ? z_out + o * XY : nullptr;

    if (lane_bin && n <= kMaxLaneFootprint) {
      if (l != cached_lanes_l) {
        cached_lanes_l = l;
        lane_rows_ready.clear();
      }
      const U8x16 valid = first_lanes(ny);  // positions y < ny
      const U8x16 zmax_lanes = U8x16{} + static_cast<uint8_t>(zmax);
      const I8x16 minus_need4 = I8x16{} - static_cast<int8_t>(need4);
      const I8x16 minus_need3 = I8x16{} - static_cast<int8_t>(need3);
      const I8x16 minus_need_any = I8x16{} - static_cast<int8_t>(need_any);
      for (int xi = 0; xi < nx; ++xi) {
        const int x = kFirstOnly ? nx - 1 - xi : xi;
        for (int r = x; r < x + w; ++r) {
          if (lane_rows_ready.has(r)) continue;
          U8x16 m = load_lanes(H + r * Y);
          for (int j = 1; j < l; ++j) m = max_lanes(m, load_lanes(H + r * Y + j));
          rowmax_lanes[r] = m;
          lane_rows_ready.add(r);
        }
        U8x16 z = rowmax_lanes[x];
        for (int i = 1; i < w; ++i) z = max_lanes(z, rowmax_lanes[x + i]);
        if (zo) std::memcpy(zo + x * Y, &z, static_cast<size_t>(ny));
        const I8x16 low_enough = reinterpret_cast<I8x16>((z <= zmax_lanes) & valid);
        if (!LaneBits(low_enough).any()) continue;
        const uint8_t* top = H + x * Y;
        const uint8_t* bottom = H + (x + w - 1) * Y;
        // Minus the corner count and minus the supported count, per lane.
        const I8x16 minus_k = (load_lanes(top) == z) + (load_lanes(bottom) == z) + (load_lanes(top + l - 1) == z) +
                              (load_lanes(bottom + l - 1) == z);
        I8x16 minus_supported{};
        for (int i = 0; i < w; ++i) {
          const uint8_t* row = H + (x + i) * Y;
          for (int j = 0; j < l; ++j) minus_supported += (load_lanes(row + j) == z);
        }
        const I8x16 minus_need = minus_k == -4 ? minus_need4 : (minus_k == -3 ? minus_need3 : minus_need_any);
        const I8x16 feasible_lanes = low_enough & (minus_supported <= minus_need);
        const LaneBits feasible(feasible_lanes);
        if (!feasible.any()) continue;
        if constexpr (kFirstOnly) {
          return encode_action(bin, o, x, feasible.highest());
        } else {
          const U8x16 ones = reinterpret_cast<U8x16>(feasible_lanes) & 1;
          std::memcpy(mo + x * Y, &ones, static_cast<size_t>(ny));
          count += feasible.count();
        }
      }
      continue;
    }

    if (l != cached_l) {
      cached_l = l;
      rows_ready.clear();
    }
    auto compute_rows = [&](int x) {  // rows x .. x + w - 1 of rowmax
      for (int r = x; r < x + w; ++r) {
        if (rows_ready.has(r)) continue;
        const uint8_t* row = H + r * Y;
        uint8_t* out = rowmax + r * kMaxBinSide;
        for (int y = 0; y < ny; ++y) out[y] = row[y];
        for (int j = 1; j < l; ++j)
          for (int y = 0; y < ny; ++y) out[y] = std::max(out[y], row[y + j]);
        rows_ready.add(r);
      }
    };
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

template <bool kFirstOnly>
int scan_other_rules(const State& state, const Block& block, int num_orientations, uint8_t* mask, uint8_t* z_out) {
  const Bin& bin = state.bin;
  const int X = bin.X, Y = bin.Y, Z = bin.Z;
  const int XY = X * Y;
  const uint8_t* H = state.h.data();
  // On the stack, as the zhao scan's: a rollout computes a mask per step.
  alignas(64) uint8_t rowmax[kMaxCells];
  alignas(64) uint8_t winmax[kMaxCells];
  int count = 0;
  for (int o = 0; o < kNumOrientations && o < num_orientations; ++o) {
    if (!orientation_offered(block, o, num_orientations)) continue;
    const Dims d = oriented(block, o);
    if (d.w < 1 || d.l < 1 || d.h < 1 || d.w > X || d.l > Y || d.h > Z) continue;
    const int nx = X - d.w + 1, ny = Y - d.l + 1, zmax = Z - d.h;
    // Window maxima: along y over l, then along x over w (every row, then every window).
    for (int r = 0; r < X; ++r)
      for (int y = 0; y < ny; ++y) {
        uint8_t m = H[r * Y + y];
        for (int j = 1; j < d.l; ++j) m = std::max(m, H[r * Y + y + j]);
        rowmax[r * Y + y] = m;
      }
    for (int xi = 0; xi < nx; ++xi) {
      const int x = kFirstOnly ? nx - 1 - xi : xi;
      for (int y = 0; y < ny; ++y) {
        uint8_t m = rowmax[x * Y + y];
        for (int i = 1; i < d.w; ++i) m = std::max(m, rowmax[(x + i) * Y + y]);
        winmax[x * Y + y] = m;
      }
      if (z_out && !kFirstOnly) std::memcpy(z_out + o * XY + x * Y, winmax + x * Y, static_cast<size_t>(ny));
      for (int yi = 0; yi < ny; ++yi) {
        const int y = kFirstOnly ? ny - 1 - yi : yi;
        const int z = winmax[x * Y + y];
        if (z > zmax) continue;
        if (bin.stability == Stability::Pct && !state.stack.stable(H, Y, d.w, d.l, d.h, z, x, y, d.density)) continue;
        if constexpr (kFirstOnly) {
          return encode_action(bin, o, x, y);
        } else {
          mask[o * XY + x * Y + y] = 1;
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

int keep_flush_actions(const State& state, const Block& block, uint8_t* mask) {
  const int X = state.bin.X, Y = state.bin.Y, xy = X * Y;
  std::vector<int> flush;
  // along_y[x * Y + y]: the max of the heights h(x, y .. y + l - 1) (a window along y), along_x the
  // same along x; the resting height of a footprint is the max of along_y over its columns. Both
  // are made once per orientation, so a whole 100 x 100 floor costs O(X * Y * (w + l)).
  std::vector<uint8_t> along_y(static_cast<size_t>(xy)), along_x(static_cast<size_t>(xy));
  int feasible = 0;
  for (int o = 0; o < kNumOrientations; ++o) {
    const uint8_t* row = mask + static_cast<ptrdiff_t>(o) * xy;
    if (std::find(row, row + xy, uint8_t{1}) == row + xy) continue;
    const Dims d = oriented(block, o);
    for (int x = 0; x < X; ++x)
      for (int y = 0; y + d.l <= Y; ++y) {
        int m = 0;
        for (int j = y; j < y + d.l; ++j) m = std::max(m, state.height(x, j));
        along_y[static_cast<size_t>(x * Y + y)] = static_cast<uint8_t>(m);
      }
    for (int x = 0; x + d.w <= X; ++x)
      for (int y = 0; y < Y; ++y) {
        int m = 0;
        for (int i = x; i < x + d.w; ++i) m = std::max(m, state.height(i, y));
        along_x[static_cast<size_t>(x * Y + y)] = static_cast<uint8_t>(m);
      }
    for (int x = 0; x + d.w <= X; ++x) {
      for (int y = 0; y + d.l <= Y; ++y) {
        const int a = (o * X + x) * Y + y;
        if (!mask[a]) continue;
        ++feasible;
        int z = 0;
        for (int i = x; i < x + d.w; ++i) z = std::max(z, static_cast<int>(along_y[static_cast<size_t>(i * Y + y)]));
        // A wall, or a column next to the footprint rising above its resting height z.
        const bool along_x_side = x == 0 || x + d.w == X || along_y[static_cast<size_t>((x - 1) * Y + y)] > z ||
                                  along_y[static_cast<size_t>((x + d.w) * Y + y)] > z;
        const bool along_y_side = y == 0 || y + d.l == Y || along_x[static_cast<size_t>(x * Y + y - 1)] > z ||
                                  along_x[static_cast<size_t>(x * Y + y + d.l)] > z;
        if (along_x_side && along_y_side) flush.push_back(a);
      }
    }
  }
  if (flush.empty()) return feasible;
  std::fill(mask, mask + static_cast<ptrdiff_t>(kNumOrientations) * xy, uint8_t{0});
  for (int a : flush) mask[a] = 1;
  return static_cast<int>(flush.size());
}

std::vector<uint8_t> feasibility_mask(const State& state, const Block& block, int num_orientations) {
  std::vector<uint8_t> m(static_cast<size_t>(state.bin.num_actions()));
  feasibility_mask(state, block, num_orientations, m.data());
  return m;
}

namespace {

// Raises the footprint of d at (x, y) to z + d.h, z its resting height (and, under the pct rule,
// records the box and hands its load down).
Placement place_at(State& state, const Dims& d, int x, int y, int z) {
  const int Y = state.bin.Y;
  if (state.bin.stability == Stability::Pct) state.stack.place(state.h.data(), Y, d.w, d.l, d.h, z, x, y, d.density);
  for (int i = x; i < x + d.w; ++i) std::memset(state.h.data() + i * Y + y, z + d.h, static_cast<size_t>(d.l));
  Placement p;
  p.x = x;
  p.y = y;
  p.z = z;
  p.dx = d.w;
  p.dy = d.l;
  p.dz = d.h;
  return p;
}

}  // namespace

Placement apply_placement(State& state, const Dims& d, int x, int y) {
  return place_at(state, d, x, y, resting_height(state, d, x, y));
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
  const int z = feasible_resting_height(state, d, a.x, a.y);
  if (z < 0) throw std::invalid_argument("action " + std::to_string(action) + " is not feasible");
  Placement p = place_at(state, d, a.x, a.y, z);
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
  state_.clear();
  placed_volume_ = 0;
  refresh();
}

void Environment::throw_sequence_exhausted() { throw std::logic_error("Environment: sequence exhausted"); }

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
    done_ = !any_feasible_action(state_, b, num_orientations_);
    return;
  }
  num_feasible_ = feasibility_mask(state_, b, num_orientations_, mask_.data());
  done_ = num_feasible_ == 0;
}

void Environment::set_mask_on_demand(bool on) {
  mask_on_demand_ = on;
  if (!on) ensure_mask();
}

void Environment::ensure_mask() const {
  if (!mask_stale_) return;
  num_feasible_ = feasibility_mask(state_, sequence_[placements_.size()], num_orientations_, mask_.data());
  mask_stale_ = false;
}

int Environment::offered_resting_height(const Block& b, const Action& a) const {
  // One placement, by the rule the mask applies (duplicate orientations are not offered).
  return orientation_offered(b, a.o, num_orientations_) ? feasible_resting_height(state_, oriented(b, a.o), a.x, a.y) : -1;
}

bool Environment::action_feasible(int action) const {
  if (done_ || action < 0 || action >= num_actions()) return false;
  if (!mask_stale_) return mask_[static_cast<size_t>(action)] != 0;
  return offered_resting_height(sequence_[placements_.size()], decode_action(state_.bin, action)) >= 0;
}

double Environment::step(int action) {
  if (done_) throw std::logic_error("Environment::step called on a finished episode");
  const auto infeasible = [action] {
    return std::invalid_argument("Environment::step: action " + std::to_string(action) + " is not feasible");
  };
  if (action < 0 || action >= num_actions()) throw infeasible();
  const Block& b = sequence_[placements_.size()];
  const Action a = decode_action(state_.bin, action);
  const Dims d = oriented(b, a.o);
  // As action_feasible decides, with the resting height found once: with a mask, the mask
  // decides (and the placement it allows is feasible); on demand, the rule.
  const int z = mask_stale_                                  ? offered_resting_height(b, a)
                : mask_[static_cast<size_t>(action)] != 0 ? feasible_resting_height(state_, d, a.x, a.y)
                                                           : -1;
  if (z < 0) throw infeasible();
  Placement p = place_at(state_, d, a.x, a.y, z);
  p.orientation = a.o;
  p.action = action;
  placements_.push_back(p);
  placed_volume_ += b.volume();
  refresh();
  return static_cast<double>(b.volume()) / state_.bin.volume();
}

}  // namespace grevit::bpp
