// The processes of a job started by an MPI launcher (mpirun, srun, PBS's mpiexec), and what the
// rest of grevit needs from them: a rank and a size, a deterministic sum of a float buffer over
// all ranks, and a few gathers. A process that was not launched by MPI, or a build without MPI
// (GREVIT_MPI=OFF), is a one-process job: rank 0 of 1, every collective a copy. MPI is started
// only when the launcher's environment says so (OMPI_COMM_WORLD_SIZE, PMIX_RANK, PMI_RANK), so a
// plain `grevit` never touches it.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace grevit::parallel {

struct World {
  int rank = 0;
  int size = 1;
  bool launched = false;  // started by an MPI launcher (mpirun -np 1 included) in a build with MPI
};

// This process's place in the job. The first call starts MPI when launched by an MPI launcher
// (MPI_THREAD_FUNNELED: only the thread that made the first call may use the collectives; worker
// threads and OpenMP never do) and arranges for MPI_Finalize at exit.
const World& world();
// Whether this build has MPI at all.
bool built_with_mpi();

// Ends every process of the job with `code` (MPI_Abort), after the caller printed why. In a
// one-process job: std::exit(code).
[[noreturn]] void abort_job(int code);
void barrier();

// What one all-reduce (or several) cost: bytes this rank sent and received, and the seconds spent
// in the collective (including waiting for the slowest rank).
struct ReduceStats {
  int64_t calls = 0;
  int64_t bytes_sent = 0, bytes_received = 0;
  double seconds = 0.0;
};

// The default bucket: 4 MiB of floats. Buckets bound the scratch memory and let the next bucket's
// exchange travel while this one is summed.
inline constexpr size_t kDefaultBucketFloats = size_t{1} << 20;

// data[i] <- sum over ranks r = 0..N-1 of rank r's data[i], the same bits on every rank, summed
// in rank order ((x_0 + x_1) + x_2) + ...: a fixed order that depends only on N, so a run repeats
// bit for bit, and for any N the result is what one process summing the N buffers in rank order
// computes. Every rank must call it with the same n and bucket size. The buffer goes in buckets
// of bucket_floats; each bucket is split into N chunks, chunk r travels to rank r (all-to-all),
// which sums it in rank order, and the sums go back to everyone (all-gather): 2 (N-1)/N of the
// buffer sent and received per rank, the bandwidth of a ring all-reduce. Adds to *stats if given.
void allreduce_sum(float* data, size_t n, ReduceStats* stats = nullptr, size_t bucket_floats = kDefaultBucketFloats);
// The same for doubles (small buffers: counts, losses), one bucket.
void allreduce_sum(double* data, size_t n);
int64_t allreduce_sum(int64_t value);
// The largest value over ranks (a flag any rank may raise).
int64_t allreduce_max(int64_t value);

// Rank 0 receives every rank's text, in rank order (its own first); the other ranks get an empty
// vector. Every rank must call it.
std::vector<std::string> gather_to_root(const std::string& mine);
// Every rank receives every rank's text, in rank order.
std::vector<std::string> all_gather(const std::string& mine);

// The contiguous share of n items that `rank` of `size` takes: [begin, end), the first n % size
// ranks one item more. Depends only on n, rank and size.
struct Share {
  size_t begin = 0, end = 0;
  size_t size() const { return end - begin; }
};
Share share_of(size_t n, int rank, int size);

}  // namespace grevit::parallel
