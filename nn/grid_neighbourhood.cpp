// The grid neighbourhood tables of the fused attention (nn/neighbourhood_attention_kernel.h):
// built once per grid, not per call, so they are not among the dispatched kernels.
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <stdexcept>
#include <string>

#include "nn/neighbourhood_attention_kernel.h"

namespace grevit::nn::kernels {

int grid_offset(int k, float spacing, int pitch) {
  const double coarse = static_cast<double>(spacing) / pitch;
  const int magnitude = pitch * static_cast<int>(std::floor(static_cast<double>(std::abs(k)) * coarse + 0.5));
  return k < 0 ? -magnitude : magnitude;
}

GridNeighbourhood make_grid_neighbourhood(int X, int Y, int radius, float spacing, int pitch) {
  if (X < 1 || Y < 1 || radius < 0 || pitch < 1 || !(spacing >= static_cast<float>(pitch)) || !std::isfinite(spacing))
    throw std::invalid_argument("make_grid_neighbourhood: grid " + std::to_string(X) + " x " +
                                std::to_string(Y) + ", radius " + std::to_string(radius) + ", spacing " +
                                std::to_string(spacing) + ", pitch " + std::to_string(pitch) +
                                ": expected X >= 1, Y >= 1, radius >= 0, pitch >= 1, spacing >= pitch");
  // A radius past the grid's longer side adds no neighbours: every cell is already within reach
  // (offsets grow by at least one per step of k at spacing >= 1).
  // Clamping first keeps the table's size arithmetic in range for any radius (a model file's
  // radius 2124266926 once overflowed it into a heap write past the table).
  radius = std::min(radius, std::max(X, Y) - 1);
  const int64_t side = 2 * static_cast<int64_t>(radius) + 1;
  const int64_t table = side * side * static_cast<int64_t>(X) * Y;
  if (side * side > std::numeric_limits<int32_t>::max() || table > (int64_t{1} << 31))
    throw std::invalid_argument("make_grid_neighbourhood: radius " + std::to_string(radius) +
                                " on a " + std::to_string(X) + " x " + std::to_string(Y) +
                                " grid gives a key table too large to index");
  GridNeighbourhood g;
  g.X = X;
  g.Y = Y;
  g.radius = radius;
  g.spacing = spacing;
  g.pitch = pitch;
  g.max_keys = static_cast<int>(side * side);
  const int N = X * Y, K = g.max_keys;
  std::vector<int> offsets;  // ascending, as k is
  for (int k = -radius; k <= radius; ++k) offsets.push_back(grid_offset(k, spacing, pitch));
  g.keys.assign(static_cast<size_t>(table), -1);
  g.reverse_slot.assign(static_cast<size_t>(table), -1);
  g.counts.assign(static_cast<size_t>(N), 0);
  for (int x = 0; x < X; ++x)
    for (int y = 0; y < Y; ++y) {
      const int n = x * Y + y;
      int c = 0;
      // x outer, y inner, offsets ascending: keys come out in ascending row-major order
      for (const int dx : offsets) {
        const int xx = x + dx;
        if (xx < 0 || xx >= X) continue;
        for (const int dy : offsets) {
          const int yy = y + dy;
          if (yy >= 0 && yy < Y) g.keys[static_cast<size_t>(n) * K + c++] = xx * Y + yy;
        }
      }
      g.counts[static_cast<size_t>(n)] = c;
    }
  for (int n = 0; n < N; ++n)
    for (int i = 0; i < g.counts[static_cast<size_t>(n)]; ++i) {
      const int m = g.keys[static_cast<size_t>(n) * K + i];
      const int32_t* km = g.keys.data() + static_cast<size_t>(m) * K;
      const int32_t* hit = std::lower_bound(km, km + g.counts[static_cast<size_t>(m)], n);
      g.reverse_slot[static_cast<size_t>(n) * K + i] = static_cast<int32_t>(hit - km);
    }
  return g;
}

}  // namespace grevit::nn::kernels
