// grevit view: a self-contained HTML page that shows packed bins in 3D in the browser.
#include <iostream>

#include "bpp/placements_file.h"
#include "bpp/render/canvas.h"
#include "bpp/render/viewer_page.h"
#include "bpp/sequences.h"
#include "commands.h"
#include "flags.h"
#include "millimetres.h"
#include "packed_runs.h"

namespace grevit::cli {

int cmd_view(const std::vector<std::string>& args) {
  std::vector<FlagSpec> specs{
      {"sequences", "FILE", "the sequence file the placements were made on", true, ""},
      {"placements", "FILE", "a placements file of grevit eval --placements (or --compare)", false, ""},
      {"compare", "A.csv,B.csv", "two or more placements files of the same sequences (a run picker)", false, ""},
      {"labels", "A,B", "the runs' names (default: the files' names without .csv)", false, ""},
      {"bin", "X,Y,Z", "bin size", true, ""},
      stability_flag_spec(),
      resolution_mm_flag_spec(),
      {"sequence-ids", "I,J,...|all", "the sequences to include", false, "all"},
      {"title", "TEXT", "the page's title", false, "grevit view"},
      {"out", "FILE.html", "the page to write", true, ""},
  };
  Flags flags("view",
              "Writes one HTML page that shows the packed bins in 3D in a browser (three.js inlined, so it\n"
              "works offline, opened from disk): rotate and zoom with the mouse, a slider over the placements\n"
              "with the next block highlighted at its chosen placement, a sequence and a run picker, the\n"
              "packing ratio. The URL hash #seq=ID&run=R&step=K opens a given state. Every placement is\n"
              "replayed and checked first, as in grevit render.",
              specs);
  if (!flags.parse(args)) return 0;
  const Grid grid = grid_flags(flags);  // --bin in cells, or in millimetres with --resolution-mm
  const bpp::Bin bin = grid.bin;         // placements are replayed and checked under its rule
  const std::string sequences_path = flags.get("sequences");
  const bpp::SequenceSet sequences = read_sequences_of(grid, sequences_path);
  const std::vector<PackedRun> runs = read_runs(flags, "view", grid.resolution_mm);
  const std::vector<long> ids = sequence_ids(flags, sequences, sequences_path, runs, "view");
  check_output_file(flags.get("out"), sequences_path, runs, "view");

  std::vector<std::string> labels;
  for (const auto& run : runs) labels.push_back(run.label);
  std::vector<render::ViewerSequence> shown;
  size_t placements = 0;
  for (long id : ids) {
    render::ViewerSequence s;
    s.id = id;
    s.blocks = sequences[static_cast<size_t>(id)];
    for (const auto& run : runs) {
      const auto& list = placements_of(run, id);
      bpp::replay_placements(bin, s.blocks, list, run.path, id);  // throws on a placement that is not valid
      s.runs.push_back(list);
      placements += list.size();
    }
    shown.push_back(std::move(s));
  }
  const std::string out = flags.get("out");
  render::write_text_file(out, render::viewer_page(flags.get("title"), bin, labels, shown));
  std::cout << "wrote " << out << ": " << shown.size() << " sequence(s), " << runs.size() << " run(s), " << placements
            << " placements\n";
  return 0;
}

}  // namespace grevit::cli
