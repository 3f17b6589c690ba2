// Fuzzes the items file reader (bpp/items.h): any bytes either parse into a distribution or throw
// bpp::InputError. A parsed one must round-trip through its JSON, and where it is valid for a
// (small) bin every sequence it makes must fit that bin, a perfect fill exactly. Anything else
// (a crash, a sanitizer report, another exception, a broken promise) is a finding.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "bpp/items.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace grevit::bpp;
  if (size < 1) return 0;
  // The first byte picks the bin (4..11 per side) and the orientations; the rest is the file.
  const Bin bin{4 + data[0] % 8, 4 + (data[0] / 8) % 8, 4 + (data[0] / 64) * 2};
  const int orientations = data[0] % 3 == 0 ? 1 : data[0] % 3 == 1 ? 2 : 6;
  const std::string text(reinterpret_cast<const char*>(data + 1), size - 1);
  try {
    const ItemDistribution d = ItemDistribution::parse(text, "fuzz");
    if (!(ItemDistribution::parse(d.to_json(), "again") == d)) std::abort();
    d.validate_for(bin, orientations);
    const std::vector<Block> seq = d.sequence(bin, size);
    long volume = 0;
    for (const Block& b : seq) {
      bool fits = false;
      for (int o = 0; o < orientations; ++o) {
        const Dims e = oriented(b, o);
        fits = fits || (e.w <= bin.X && e.l <= bin.Y && e.h <= bin.Z);
      }
      if (!fits) std::abort();
      volume += b.volume();
    }
    if (d.kind() == ItemDistribution::Kind::PerfectFill && volume != bin.volume()) std::abort();
  } catch (const InputError&) {
  }
  return 0;
}
