// offline_ceiling: the most any policy could pack on a sequence set if it knew every block in
// advance (still placing them in arrival order, under the stability rule). A breadth-first search
// over every heightmap reachable after k blocks, deduplicated; the ratio of a sequence is the
// volume of the longest prefix that some placement order can hold. Exact when no level exceeds
// --max-states (else the level is cut there and the figure is a lower bound, said on stderr).
//
//   build/examples/offline_ceiling --sequences data/robot_8x8x8.csv --bin 8,8,8 --orientations 2
#include <cstdio>
#include <iostream>
#include <set>
#include <string>
#include <vector>

#include "bpp/environment.h"
#include "bpp/sequences.h"
#include "flags.h"

using namespace grevit;

int main(int argc, char** argv) {
  return cli::run_reporting_errors([&] {
    cli::Flags flags("offline_ceiling", "Upper bound of any online policy's packing ratio: an exhaustive search that knows the whole sequence.",
                     {{"sequences", "FILE", "sequence file", true, ""},
                      {"bin", "X,Y,Z", "bin size", true, ""},
                      {"orientations", "1|2|6", "allowed orientations", false, "6"},
                      {"max-states", "N", "distinct heightmaps kept per level", false, "1000000"}});
    if (!flags.parse(std::vector<std::string>(argv + 1, argv + argc))) return 0;
    const bpp::Bin bin = flags.get_bin("bin");
    const int orientations = cli::orientations_flag(flags);
    const size_t max_states = static_cast<size_t>(flags.get_int("max-states", 1, 100000000));
    const bpp::SequenceSet set = bpp::read_sequences_file(flags.get("sequences"), bin);
    using Heights = std::string;  // X*Y heights, one byte each
    double sum = 0;
    size_t whole = 0, truncated = 0;
    std::vector<uint8_t> mask(static_cast<size_t>(bin.num_actions()));
    for (const auto& seq : set) {
      std::set<Heights> level{Heights(static_cast<size_t>(bin.cells()), '\0')};
      long volume = 0;
      for (const bpp::Block& block : seq) {
        std::set<Heights> next;
        for (const Heights& h : level) {
          bpp::State s(bin);
          std::copy(h.begin(), h.end(), reinterpret_cast<char*>(s.h.data()));
          bpp::feasibility_mask(s, block, orientations, mask.data());
          for (int a = 0; a < bin.num_actions() && next.size() < max_states; ++a) {
            if (!mask[static_cast<size_t>(a)]) continue;
            bpp::State t = s;
            bpp::apply_action(t, block, a, orientations);
            next.insert(Heights(reinterpret_cast<const char*>(t.h.data()), static_cast<size_t>(bin.cells())));
          }
          if (next.size() >= max_states) {
            ++truncated;
            break;
          }
        }
        if (next.empty()) break;
        volume += block.volume();
        level.swap(next);
      }
      sum += static_cast<double>(volume) / bin.volume();
      if (volume == bin.volume()) ++whole;
    }
    std::printf("%zu sequences: offline ceiling %.4f, %zu packed whole\n", set.size(), sum / static_cast<double>(set.size()), whole);
    if (truncated) std::cerr << "offline_ceiling: " << truncated << " levels cut at --max-states: a lower bound\n";
    return 0;
  });
}
