// grevit render: pictures (PNG or SVG) of packed bins from a sequence file and placements files.
#include <sys/resource.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <iostream>

#include "bpp/agent/trainer.h"
#include "bpp/placements_file.h"
#include "bpp/render/bin_view.h"
#include "bpp/sequences.h"
#include "commands.h"
#include "flags.h"
#include "millimetres.h"
#include "packed_runs.h"

namespace grevit::cli {

namespace {

std::string fixed3(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3f", v);
  return buf;
}

// The memory this process may use: the machine's (/proc/meminfo MemTotal, as train reads it),
// or the address-space limit when that is lower. 0 when neither is known.
int64_t memory_limit_bytes() {
  int64_t limit = bpp::agent::machine_memory_bytes();
  rlimit rl{};
  if (::getrlimit(RLIMIT_AS, &rl) == 0 && rl.rlim_cur != RLIM_INFINITY) {
    const auto as = static_cast<int64_t>(rl.rlim_cur);
    limit = limit > 0 ? std::min(limit, as) : as;
  }
  return limit;
}

double volume_ratio(const bpp::Bin& bin, const std::vector<bpp::Placement>& placed, size_t count) {
  long volume = 0;
  for (size_t k = 0; k < count; ++k) volume += static_cast<long>(placed[k].dx) * placed[k].dy * placed[k].dz;
  return static_cast<double>(volume) / bin.volume();
}

// The picture of one run on one sequence after `step` placements (all when step < 0).
render::BinPicture picture(const PackedRun& run, const bpp::Bin& bin, const std::vector<bpp::Block>& blocks,
                           long sequence, long step) {
  const std::vector<bpp::Placement>& all = placements_of(run, sequence);
  const size_t n = all.size();
  if (step > static_cast<long>(n))
    throw bpp::InputError("--step " + std::to_string(step) + ": sequence " + std::to_string(sequence) + " in " +
                          run.path + " has only " + std::to_string(n) + " placements");
  const size_t k = step < 0 ? n : static_cast<size_t>(step);
  render::BinPicture pic;
  pic.bin = bin;
  pic.placed.assign(all.begin(), all.begin() + static_cast<long>(k));
  if (k < n) pic.next = all[k];
  pic.colour_steps = static_cast<int>(n);
  pic.heights = bpp::replay_placements(bin, blocks, all, run.path, sequence, static_cast<long>(k));
  pic.title = "sequence " + std::to_string(sequence) + "   " + run.label;
  if (step < 0) {
    pic.caption = "ratio " + fixed3(volume_ratio(bin, all, n)) + ", " + std::to_string(n) + " of " +
                  std::to_string(blocks.size()) + " blocks placed";
  } else {
    pic.caption = "after " + std::to_string(k) + " of " + std::to_string(n) + " placements: ratio " +
                  fixed3(volume_ratio(bin, all, k)) + " (final " + fixed3(volume_ratio(bin, all, n)) + ")";
  }
  return pic;
}

}  // namespace

int cmd_render(const std::vector<std::string>& args) {
  std::vector<FlagSpec> specs{
      {"sequences", "FILE", "the sequence file the placements were made on", true, ""},
      {"placements", "FILE", "a placements file of grevit eval --placements (or --compare)", false, ""},
      {"compare", "A.csv,B.csv", "two or more placements files of the same sequences, drawn side by side", false, ""},
      {"labels", "A,B", "the runs' names in the captions (default: the files' names without .csv)", false, ""},
      {"bin", "X,Y,Z", "bin size", true, ""},
      stability_flag_spec(),
      resolution_mm_flag_spec(),
      {"sequence-ids", "I,J,...", "the sequences to draw (ids in the sequence file)", false, "0"},
      {"step", "K", "draw each bin after its first K placements, the next one outlined in red", false, ""},
      {"columns", "N", "pictures per row (default: the number of runs with --compare, else up to 3)", false, ""},
      {"out", "FILE", "the picture to write: FILE.png or FILE.svg", true, ""},
  };
  Flags flags("render",
              "Draws packed bins: an isometric view with every block coloured by its arrival step, the bin's\n"
              "frame, the heightmap seen from above and a caption (sequence, run, packing ratio, blocks placed).\n"
              "One picture per sequence and run; with --compare, one row per sequence and one column per run.\n"
              "Every placement is replayed and checked (its block, inside the bin, resting where it says, stable).",
              specs);
  if (!flags.parse(args)) return 0;
  const Grid grid = grid_flags(flags);  // --bin in cells, or in millimetres with --resolution-mm
  const bpp::Bin bin = grid.bin;         // placements are replayed and checked under its rule
  const std::string out = flags.get("out");
  const std::string extension = std::filesystem::path(out).extension().string();
  if (extension != ".png" && extension != ".svg")
    throw UsageError("grevit render: --out '" + out + "': expected a file name ending in .png or .svg");
  const long step = flags.has("step") ? flags.get_int("step", 0, 100000) : -1;

  const std::string sequences_path = flags.get("sequences");
  const bpp::SequenceSet sequences = read_sequences_of(grid, sequences_path);
  const std::vector<PackedRun> runs = read_runs(flags, "render", grid.resolution_mm);
  const std::vector<long> ids = sequence_ids(flags, sequences, sequences_path, runs, "render");
  check_output_file(out, sequences_path, runs, "render");

  std::vector<render::BinPicture> pictures;
  for (long id : ids)
    for (const auto& run : runs) pictures.push_back(picture(run, bin, sequences[static_cast<size_t>(id)], id, step));
  const int default_columns = runs.size() > 1 ? static_cast<int>(runs.size()) : std::min<int>(3, static_cast<int>(ids.size()));
  const int columns = flags.has("columns") ? static_cast<int>(flags.get_int("columns", 1, 64)) : default_columns;
  const render::FigureSize size = render::figure_size(pictures.size(), columns);
  if (extension == ".png") {
    // The canvas is allocated whole: refuse, as train does, what this machine (or the process's
    // address-space limit) cannot hold, before allocating it.
    const int64_t need = render::raster_bytes(size.width, size.height);
    const int64_t have = memory_limit_bytes();
    auto mb = [](int64_t bytes) { return std::to_string((bytes + (1 << 20) - 1) >> 20) + " MB"; };
    if (have > 0 && need > have)
      throw bpp::InputError("grevit render: a " + std::to_string(size.width) + "x" + std::to_string(size.height) +
                            " pixel figure (" + std::to_string(pictures.size()) + " pictures in " +
                            std::to_string(columns) + " columns) needs about " + mb(need) + ", more than the " +
                            mb(have) + " this machine allows; draw fewer --sequence-ids, or write .svg");
    render::RasterCanvas canvas(size.width, size.height, render::kBackground);
    render::draw_figure(canvas, pictures, columns);
    render::write_png(out, canvas.image());
  } else {
    render::SvgCanvas canvas(size.width, size.height, render::kBackground);
    render::draw_figure(canvas, pictures, columns);
    render::write_text_file(out, canvas.document());
  }
  std::cout << "wrote " << out << ": " << pictures.size() << " bin(s), " << size.width << "x" << size.height << " pixels\n";
  return 0;
}

}  // namespace grevit::cli
