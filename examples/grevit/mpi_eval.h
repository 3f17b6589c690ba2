// What grevit eval and grevit train need to run as an MPI job (mpirun -np N grevit ...): every rank
// runs the command, rank 0 alone prints and writes, and a rank that fails stops the whole job.
// In a one-process job (no mpirun, one rank, or a build without MPI) these are pass-throughs.
#pragma once

#include <functional>

#include "bpp/policy.h"
#include "bpp/sequences.h"

namespace grevit::cli {

// Runs `body` on this rank. With several ranks the ranks other than 0 write nothing to stdout
// (their tables and progress would repeat rank 0's), and a rank whose body fails prints its
// error (run_reporting_errors) and ends every rank of the job with that exit code (MPI_Abort),
// so a job never hangs with one rank gone.
int run_on_every_rank(const std::function<int()>& body);

// This rank's contiguous share of `set` (parallel::share_of): sequences begin..end-1.
bpp::SequenceSet this_ranks_share(const bpp::SequenceSet& set);

// The results of every rank's share (`mine`, this rank's, played on this_ranks_share of a set of
// n sequences) on rank 0, in sequence order, ratios and placements bit for bit; the other ranks
// get an empty vector.
std::vector<bpp::EpisodeResult> gather_episodes(const std::vector<bpp::EpisodeResult>& mine, size_t n);

}  // namespace grevit::cli
