#include "packed_runs.h"

#include <algorithm>
#include <charconv>
#include <csignal>
#include <filesystem>
#include <set>

#include "millimetres.h"

namespace grevit::cli {

std::vector<PackedRun> read_runs(const Flags& flags, const std::string& command, double resolution_mm) {
  if (flags.has("placements") == flags.has("compare"))
    throw UsageError("grevit " + command + ": give exactly one of --placements FILE or --compare A.csv,B.csv");
  const std::vector<std::string> paths =
      flags.has("placements") ? std::vector<std::string>{flags.get("placements")} : flags.get_list("compare");
  if (flags.has("compare") && paths.size() < 2)
    throw UsageError("grevit " + command + ": --compare '" + flags.get("compare") +
                     "': expected two or more placements files, comma-separated");
  std::vector<std::string> labels;
  if (flags.has("labels")) {
    labels = flags.get_list("labels");
    if (labels.size() != paths.size())
      throw UsageError("grevit " + command + ": --labels '" + flags.get("labels") + "' has " +
                       std::to_string(labels.size()) + " names for " + std::to_string(paths.size()) + " placements file(s)");
  }
  std::vector<PackedRun> runs;
  for (size_t i = 0; i < paths.size(); ++i) {
    PackedRun run;
    run.path = paths[i];
    run.label = labels.empty() ? std::filesystem::path(paths[i]).stem().string() : labels[i];
    run.placements = resolution_mm > 0 ? read_placements_mm_file(paths[i], resolution_mm)
                                         : bpp::read_placements_file(paths[i]);
    runs.push_back(std::move(run));
  }
  return runs;
}

const std::vector<bpp::Placement>& placements_of(const PackedRun& run, long sequence) {
  static const std::vector<bpp::Placement> kNone;
  const auto it = run.placements.find(sequence);
  return it == run.placements.end() ? kNone : it->second;
}

std::vector<long> sequence_ids(const Flags& flags, const bpp::SequenceSet& sequences, const std::string& sequences_path,
                               const std::vector<PackedRun>& runs, const std::string& command) {
  const std::string text = flags.get("sequence-ids");
  std::vector<long> ids;
  if (text == "all") {
    long last = -1;
    for (const auto& run : runs)
      if (!run.placements.empty()) last = std::max(last, run.placements.rbegin()->first);
    for (long id = 0; id <= last; ++id) ids.push_back(id);
  } else {
    std::set<long> seen;
    for (const auto& item : flags.get_list("sequence-ids")) {
      long id = -1;
      const auto [ptr, ec] = std::from_chars(item.data(), item.data() + item.size(), id);
      if (ec != std::errc() || ptr != item.data() + item.size() || id < 0)
        throw UsageError("grevit " + command + ": --sequence-ids '" + text + "': '" + item +
                         "' is not a sequence id (expected non-negative integers, comma-separated, or all)");
      if (!seen.insert(id).second)
        throw UsageError("grevit " + command + ": --sequence-ids: sequence " + std::to_string(id) +
                         " is named twice (each id once)");
      ids.push_back(id);
    }
  }
  if (ids.empty()) throw bpp::InputError("grevit " + command + ": the placements files have no placements");
  for (long id : ids) {
    if (id >= static_cast<long>(sequences.size()))
      throw bpp::InputError("sequence " + std::to_string(id) + " is not in " + sequences_path + " (it has sequences 0.." +
                            std::to_string(static_cast<long>(sequences.size()) - 1) + ")");
    for (const auto& run : runs) {
      // Sequences are written in order; a missing id inside the file's range is a sequence whose
      // first block did not fit, one past its last id was never played.
      const long last = run.placements.empty() ? -1 : run.placements.rbegin()->first;
      if (id > last)
        throw bpp::InputError("sequence " + std::to_string(id) + " is not in " + run.path +
                              (last < 0 ? std::string(" (it has no placements)")
                                        : " (it has sequences 0.." + std::to_string(last) + ")"));
    }
  }
  return ids;
}

void check_output_file(const std::string& out, const std::string& sequences_path, const std::vector<PackedRun>& runs,
                       const std::string& command) {
  std::vector<std::string> inputs{sequences_path};
  for (const auto& run : runs) inputs.push_back(run.path);
  for (const auto& input : inputs) {
    std::error_code ec;
    if (std::filesystem::equivalent(out, input, ec))
      throw UsageError("grevit " + command + ": --out '" + out + "' is the input file '" + input +
                       "'; writing it would replace what it is drawn from (choose another --out)");
  }
  std::signal(SIGXFSZ, SIG_IGN);
}

}  // namespace grevit::cli
