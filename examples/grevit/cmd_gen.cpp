// grevit gen: writes a sequence file.
#include <iostream>

#include "bpp/sequences.h"
#include "commands.h"
#include "flags.h"

namespace grevit::cli {

int cmd_gen(const std::vector<std::string>& args) {
  Flags flags("gen",
              "Generates block sequences into a CSV file (header sequence,x,y,z). Sequence i uses the\n"
              "stream sequence_seed(seed, i), so the result depends only on the flags.",
              {{"data", "random|cut1|cut2", "dataset to generate", true, ""},
               {"bin", "X,Y,Z", "bin size; block sides are 2..floor(min side / 2)", true, ""},
               {"count", "N", "number of sequences", true, ""},
               {"seed", "S", "seed (non-negative integer)", true, ""},
               {"out", "FILE", "output sequence file", true, ""}});
  if (!flags.parse(args)) return 0;
  bpp::Dataset dataset;
  try {
    dataset = bpp::parse_dataset(flags.get("data"));
  } catch (const bpp::InputError& e) {
    throw UsageError(std::string("grevit gen: --data: ") + e.what());
  }
  const bpp::Bin bin = flags.get_bin("bin");
  const int count = static_cast<int>(flags.get_int("count", 1, 1000000));
  const uint64_t seed = flags.get_u64("seed");
  const std::string out = flags.get("out");
  bpp::SequenceSet set;
  try {
    set = bpp::generate_sequences(dataset, bin, count, seed);
  } catch (const bpp::InputError& e) {
    throw UsageError(std::string("grevit gen: ") + e.what());
  }
  bpp::write_sequences_file(out, set);
  size_t blocks = 0;
  for (const auto& s : set) blocks += s.size();
  std::cout << "wrote " << out << ": " << set.size() << " " << bpp::dataset_name(dataset) << " sequences, "
            << blocks << " blocks, bin " << bpp::to_string(bin) << ", seed " << seed << "\n";
  return 0;
}

}  // namespace grevit::cli
