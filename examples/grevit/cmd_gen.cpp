// grevit gen: writes a sequence file.
#include <iostream>

#include "bpp/items.h"
#include "bpp/sequences.h"
#include "commands.h"
#include "flags.h"

namespace grevit::cli {

int cmd_gen(const std::vector<std::string>& args) {
  Flags flags("gen",
              "Generates block sequences into a CSV file (header sequence,x,y,z). Sequence i uses the\n"
              "stream sequence_seed(seed, i), so the result depends only on the flags (and the items file).",
              {{"data", "random|cut1|cut2", "built-in dataset to generate (or --items)", false, ""},
               {"items", "FILE", "item distribution to generate from, a JSON file (README, \"Item distributions\")",
                false, ""},
               {"bin", "X,Y,Z", "bin size; built-in block sides are 2..floor(min side / 2)", true, ""},
               {"orientations", "1|2|6", "with --items: every block must fit the bin in these orientations", false,
                "6"},
               {"count", "N", "number of sequences", true, ""},
               {"seed", "S", "seed (non-negative integer)", true, ""},
               {"out", "FILE", "output sequence file", true, ""}});
  if (!flags.parse(args)) return 0;
  if (flags.has("data") == flags.has("items")) throw UsageError("grevit gen: give exactly one of --data NAME or --items FILE");
  const bpp::Bin bin = flags.get_bin("bin");
  const int orientations = orientations_flag(flags);
  bpp::ItemDistribution items;
  if (flags.has("data")) {
    try {
      items = bpp::ItemDistribution::builtin(bpp::parse_dataset(flags.get("data")));
    } catch (const bpp::InputError& e) {
      throw UsageError(std::string("grevit gen: --data: ") + e.what());
    }
  } else {
    items = bpp::ItemDistribution::read_file(flags.get("items"));
    items.validate_for(bin, orientations);
  }
  const int count = static_cast<int>(flags.get_int("count", 1, 1000000));
  const uint64_t seed = flags.get_u64("seed");
  const std::string out = flags.get("out");
  bpp::SequenceSet set;
  try {
    set = items.sequences(bin, count, seed);
  } catch (const bpp::InputError& e) {
    if (flags.has("items")) throw;
    throw UsageError(std::string("grevit gen: ") + e.what());
  }
  bpp::write_sequences_file(out, set);
  size_t blocks = 0;
  for (const auto& s : set) blocks += s.size();
  std::cout << "wrote " << out << ": " << set.size() << " " << items.label() << " sequences, " << blocks
            << " blocks, bin " << bpp::to_string(bin) << ", seed " << seed << "\n";
  return 0;
}

}  // namespace grevit::cli
