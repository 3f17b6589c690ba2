// What grevit render and grevit view share: reading the placements files named by --placements or
// --compare (with --labels), and choosing the sequences to show (--sequence-ids).
#pragma once

#include <string>
#include <vector>

#include "bpp/placements_file.h"
#include "bpp/sequences.h"
#include "flags.h"

namespace grevit::cli {

// One placements file: one policy's run over (a prefix of) a sequence file.
struct PackedRun {
  std::string path;
  std::string label;  // from --labels, else the file name without its extension
  bpp::PlacementSet placements;
};

// The runs of --placements FILE or --compare A,B,... (exactly one of the two; --compare needs two
// files or more) with their --labels. Throws UsageError on bad flags, InputError on bad files.
// resolution_mm > 0: the files are in millimetres (millimetres.h, read_placements_mm).
std::vector<PackedRun> read_runs(const Flags& flags, const std::string& command, double resolution_mm = 0);

// The placements of `sequence` in `run` (none when its first block did not fit).
const std::vector<bpp::Placement>& placements_of(const PackedRun& run, long sequence);

// The ids of --sequence-ids ("all": every sequence that has placements in a run). Each must be in
// the sequence file and in the range of every run's file; otherwise InputError naming the id and
// the file. An id given twice is a UsageError.
std::vector<long> sequence_ids(const Flags& flags, const bpp::SequenceSet& sequences, const std::string& sequences_path,
                               const std::vector<PackedRun>& runs, const std::string& command);

// Refuses (UsageError) an --out that is one of the input files, by filesystem identity (another
// spelling, a hard or symbolic link): the picture would replace the data it was drawn from.
// Also sets SIGXFSZ to be ignored, so that a file-size limit fails the write with an error
// instead of killing the program.
void check_output_file(const std::string& out, const std::string& sequences_path, const std::vector<PackedRun>& runs,
                       const std::string& command);

}  // namespace grevit::cli
