// grevit gen: writes a sequence file.
#include <unistd.h>

#include <cerrno>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>

#include "bpp/items.h"
#include "bpp/sequences.h"
#include "commands.h"
#include "flags.h"

namespace grevit::cli {

namespace {

// The most blocks one file may hold: about 1.2 GB of CSV. A set is streamed (one sequence in
// memory at a time), so this bounds the disk and the time, not the memory.
constexpr int64_t kMaxGenBlocks = 100'000'000;

}  // namespace

int cmd_gen(const std::vector<std::string>& args) {
  Flags flags("gen",
              "Generates block sequences into a CSV file (header sequence,x,y,z, and a density column when the\n"
              "items give densities). Sequence i uses the\n"
              "stream sequence_seed(seed, i), so the result depends only on the flags (and the items file).\n"
              "At most " + std::to_string(kMaxGenBlocks) + " blocks in all (--count times the longest sequence).",
              {{"data", "random|cut1|cut2", "built-in dataset to generate (or --items)", false, ""},
               {"items", "FILE", "item distribution to generate from, a JSON file (docs/cli.md, \"Item distributions\")",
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
  const int64_t longest = items.max_sequence_length(bin);
  if (longest * count > kMaxGenBlocks)
    throw UsageError("grevit gen: --count " + std::to_string(count) + " sequences of up to " + std::to_string(longest) +
                     " blocks (" + items.label() + " on bin " + bpp::to_string(bin) + ") can hold " +
                     std::to_string(longest * count) + " blocks; a file holds at most " + std::to_string(kMaxGenBlocks) +
                     " (lower --count, or the items' \"length\")");

  // Each sequence is written as it is drawn, in write_sequences' format (bpp/sequences.h), into a
  // temporary file renamed onto --out once complete: a full disk leaves no partial sequence file.
  // An --out that exists and is no regular file (/dev/null, /dev/stdout, a pipe) is written in place.
  std::signal(SIGXFSZ, SIG_IGN);  // a file-size limit fails the write instead of killing gen
  std::error_code status_error;
  const auto status = std::filesystem::status(out, status_error);
  const bool in_place = std::filesystem::exists(status) && !std::filesystem::is_regular_file(status);
  const std::string tmp = in_place ? out : out + ".tmp-" + std::to_string(::getpid());
  std::ofstream file(tmp, std::ios::binary | (in_place ? std::ios::openmode{} : std::ios::trunc));
  if (!file) throw bpp::InputError(out + ": cannot open '" + tmp + "' for writing: " + std::strerror(errno));
  auto drop = [&] {
    file.close();
    if (!in_place) std::remove(tmp.c_str());
  };
  auto fail = [&](const std::string& what) {
    drop();
    throw bpp::InputError(out + ": " + what + " (disk full or a file-size limit?)");
  };
  const bool densities = items.draws_densities();
  bpp::write_sequences_header(file, densities);
  size_t blocks = 0;
  try {
    for (int i = 0; i < count && file; ++i) {
      const std::vector<bpp::Block> seq = items.sequence(bin, bpp::sequence_seed(seed, static_cast<uint64_t>(i)));
      bpp::write_sequence_rows(file, static_cast<size_t>(i), seq, densities);
      blocks += seq.size();
    }
  } catch (const bpp::InputError& e) {
    drop();
    if (flags.has("items")) throw;
    throw UsageError(std::string("grevit gen: ") + e.what());  // a built-in dataset the bin cannot hold
  }
  file.flush();
  if (!file) fail("write failed");
  file.close();
  if (!file) fail("closing the file failed");
  std::error_code ec;
  if (!in_place) std::filesystem::rename(tmp, out, ec);
  if (ec) {
    std::remove(tmp.c_str());
    throw bpp::InputError(out + ": cannot replace it with '" + tmp + "': " + ec.message());
  }
  std::cout << "wrote " << out << ": " << count << " " << items.label() << " sequences, " << blocks << " blocks, bin "
            << bpp::to_string(bin) << ", seed " << seed << "\n";
  return 0;
}

}  // namespace grevit::cli
