// Fuzzes the sequence file reader: any bytes either parse into sequences that satisfy the
// format's rules, or throw bpp::InputError. Anything else (a crash, a sanitizer report, another
// exception) is a finding.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <sstream>
#include <string>

#include "bpp/sequences.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace grevit::bpp;
  const std::string text(reinterpret_cast<const char*>(data), size);
  // The first byte picks a bin check (none, or a bin up to 32x32x32) so both paths are covered.
  std::optional<Bin> bin;
  if (size > 0 && data[0] % 2 == 1) bin = Bin{1 + data[0] % 32, 1 + (data[0] / 2) % 32, 10};
  std::istringstream in(text);
  try {
    const SequenceSet set = read_sequences(in, "fuzz", bin);
    if (set.empty()) std::abort();  // the reader promises at least one block
    for (const auto& seq : set)
      for (const Block& b : seq)
        if (seq.empty() || b.x < 1 || b.y < 1 || b.z < 1 || b.x > kMaxBlockSide || b.y > kMaxBlockSide ||
            b.z > kMaxBlockSide || !(std::isfinite(b.density) && b.density > 0))
          std::abort();
    // What was read writes back and reads again to the same set.
    std::stringstream out;
    write_sequences(out, set);
    if (!(read_sequences(out, "fuzz-again") == set)) std::abort();
  } catch (const InputError&) {
  }
  return 0;
}
