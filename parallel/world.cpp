#include "parallel/world.h"

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <stdexcept>

#ifdef GREVIT_WITH_MPI
#include <mpi.h>
#endif

namespace grevit::parallel {

namespace {

[[maybe_unused]] bool launched_by_mpi() {
  // Open MPI's mpirun, PMIx launchers (srun --mpi=pmix, prterun) and PMI-1/2 ones (MPICH, srun).
  for (const char* name : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE"})
    if (std::getenv(name) != nullptr) return true;
  return false;
}

#ifdef GREVIT_WITH_MPI
void finalize_at_exit() {
  int finalized = 0;
  MPI_Finalized(&finalized);
  if (!finalized) MPI_Finalize();
}

int checked_int(size_t n, const char* what) {
  if (n > static_cast<size_t>(std::numeric_limits<int>::max()))
    throw std::length_error(std::string("grevit::parallel: ") + what + " of " + std::to_string(n) +
                            " elements exceeds MPI's int count (2^31 - 1)");
  return static_cast<int>(n);
}
#endif

}  // namespace

bool built_with_mpi() {
#ifdef GREVIT_WITH_MPI
  return true;
#else
  return false;
#endif
}

const World& world() {
  static const World w = [] {
    World out;
#ifdef GREVIT_WITH_MPI
    if (!launched_by_mpi()) return out;
    int initialised = 0;
    MPI_Initialized(&initialised);
    if (!initialised) {
      int provided = 0;
      MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided);
      std::atexit(finalize_at_exit);
    }
    out.launched = true;
    MPI_Comm_rank(MPI_COMM_WORLD, &out.rank);
    MPI_Comm_size(MPI_COMM_WORLD, &out.size);
#endif
    return out;
  }();
  return w;
}

void abort_job(int code) {
#ifdef GREVIT_WITH_MPI
  if (world().size > 1) MPI_Abort(MPI_COMM_WORLD, code);
#endif
  std::exit(code);
}

void barrier() {
#ifdef GREVIT_WITH_MPI
  if (world().size > 1) MPI_Barrier(MPI_COMM_WORLD);
#endif
}

Share share_of(size_t n, int rank, int size) {
  const size_t r = static_cast<size_t>(rank), s = static_cast<size_t>(std::max(size, 1));
  const size_t base = n / s, extra = n % s;
  Share out;
  out.begin = r * base + std::min(r, extra);
  out.end = out.begin + base + (r < extra ? 1 : 0);
  return out;
}

void allreduce_sum(float* data, size_t n, ReduceStats* stats, size_t bucket_floats) {
  const auto t0 = std::chrono::steady_clock::now();
  const World& w = world();
  if (stats) ++stats->calls;
  if (w.size == 1 || n == 0) return;
#ifdef GREVIT_WITH_MPI
  const size_t N = static_cast<size_t>(w.size), me = static_cast<size_t>(w.rank);
  const size_t bucket = std::max<size_t>(bucket_floats, 1);
  struct Bucket {
    size_t offset = 0, length = 0;
    std::vector<int> counts, displs;  // chunk r of the bucket: rank r's to sum
    std::vector<int> recv_counts, recv_displs;  // kept until the exchange completes (MPI-3)
    std::vector<float> received;      // every rank's copy of this rank's chunk, in rank order
    MPI_Request exchange = MPI_REQUEST_NULL, gather = MPI_REQUEST_NULL;
  };
  std::vector<Bucket> buckets;
  for (size_t off = 0; off < n; off += bucket) {
    Bucket b;
    b.offset = off;
    b.length = std::min(bucket, n - off);
    checked_int(b.length, "an all-reduce bucket");
    for (size_t r = 0; r < N; ++r) {
      const Share s = share_of(b.length, static_cast<int>(r), static_cast<int>(N));
      b.counts.push_back(static_cast<int>(s.size()));
      b.displs.push_back(static_cast<int>(s.begin));
    }
    buckets.push_back(std::move(b));
  }
  int64_t sent = 0, received = 0;
  // Every bucket's exchange starts at once; each is summed as soon as it has arrived, and its
  // sums go back while the next bucket is summed.
  for (Bucket& b : buckets) {
    const int mine = b.counts[me];
    b.received.resize(static_cast<size_t>(mine) * N);
    b.recv_counts.assign(N, mine);
    b.recv_displs.resize(N);
    for (size_t r = 0; r < N; ++r) b.recv_displs[r] = static_cast<int>(r) * mine;
    MPI_Ialltoallv(data + b.offset, b.counts.data(), b.displs.data(), MPI_FLOAT, b.received.data(),
                   b.recv_counts.data(), b.recv_displs.data(), MPI_FLOAT, MPI_COMM_WORLD, &b.exchange);
    sent += static_cast<int64_t>(b.length - static_cast<size_t>(mine)) * 4;
    received += static_cast<int64_t>(mine) * static_cast<int64_t>(N - 1) * 4;
  }
  for (Bucket& b : buckets) {
    MPI_Wait(&b.exchange, MPI_STATUS_IGNORE);
    const size_t mine = static_cast<size_t>(b.counts[me]);
    float* out = data + b.offset + static_cast<size_t>(b.displs[me]);
    for (size_t j = 0; j < mine; ++j) {
      float s = b.received[j];
      for (size_t r = 1; r < N; ++r) s += b.received[r * mine + j];
      out[j] = s;
    }
    MPI_Iallgatherv(MPI_IN_PLACE, 0, MPI_DATATYPE_NULL, data + b.offset, b.counts.data(), b.displs.data(), MPI_FLOAT,
                    MPI_COMM_WORLD, &b.gather);
    sent += static_cast<int64_t>(mine) * static_cast<int64_t>(N - 1) * 4;
    received += static_cast<int64_t>(b.length - mine) * 4;
  }
  for (Bucket& b : buckets) MPI_Wait(&b.gather, MPI_STATUS_IGNORE);
  if (stats) {
    stats->bytes_sent += sent;
    stats->bytes_received += received;
    stats->seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
#else
  (void)t0;
  (void)data;
  (void)bucket_floats;
#endif
}

void allreduce_sum(double* data, size_t n) {
  const World& w = world();
  if (w.size == 1 || n == 0) {
    (void)data;
    return;
  }
#ifdef GREVIT_WITH_MPI
  // Every rank gathers every buffer and sums in rank order: the same bits everywhere.
  std::vector<double> all(n * static_cast<size_t>(w.size));
  MPI_Allgather(data, checked_int(n, "a double all-reduce"), MPI_DOUBLE, all.data(), static_cast<int>(n), MPI_DOUBLE,
                MPI_COMM_WORLD);
  for (size_t i = 0; i < n; ++i) {
    double s = all[i];
    for (size_t r = 1; r < static_cast<size_t>(w.size); ++r) s += all[r * n + i];
    data[i] = s;
  }
#endif
}

int64_t allreduce_sum(int64_t value) {
#ifdef GREVIT_WITH_MPI
  if (world().size > 1) {
    int64_t out = 0;
    MPI_Allreduce(&value, &out, 1, MPI_INT64_T, MPI_SUM, MPI_COMM_WORLD);
    return out;
  }
#endif
  return value;
}

int64_t allreduce_max(int64_t value) {
#ifdef GREVIT_WITH_MPI
  if (world().size > 1) {
    int64_t out = 0;
    MPI_Allreduce(&value, &out, 1, MPI_INT64_T, MPI_MAX, MPI_COMM_WORLD);
    return out;
  }
#endif
  return value;
}

namespace {

std::vector<std::string> gather(const std::string& mine, bool everyone) {
  const World& w = world();
  if (w.size == 1) return {mine};
#ifdef GREVIT_WITH_MPI
  const int length = checked_int(mine.size(), "a gathered text");
  std::vector<int> lengths(static_cast<size_t>(w.size));
  if (everyone)
    MPI_Allgather(&length, 1, MPI_INT, lengths.data(), 1, MPI_INT, MPI_COMM_WORLD);
  else
    MPI_Gather(&length, 1, MPI_INT, lengths.data(), 1, MPI_INT, 0, MPI_COMM_WORLD);
  std::vector<int> displs(static_cast<size_t>(w.size), 0);
  size_t total = 0;
  if (everyone || w.rank == 0)
    for (size_t r = 0; r < lengths.size(); ++r) {
      displs[r] = checked_int(total, "the gathered texts");
      total += static_cast<size_t>(lengths[r]);
    }
  checked_int(total, "the gathered texts");
  std::string all(total, '\0');
  if (everyone)
    MPI_Allgatherv(mine.data(), length, MPI_CHAR, all.data(), lengths.data(), displs.data(), MPI_CHAR, MPI_COMM_WORLD);
  else
    MPI_Gatherv(mine.data(), length, MPI_CHAR, all.data(), lengths.data(), displs.data(), MPI_CHAR, 0, MPI_COMM_WORLD);
  if (!everyone && w.rank != 0) return {};
  std::vector<std::string> out;
  for (size_t r = 0; r < lengths.size(); ++r)
    out.push_back(all.substr(static_cast<size_t>(displs[r]), static_cast<size_t>(lengths[r])));
  return out;
#else
  (void)everyone;
  return {mine};
#endif
}

}  // namespace

std::vector<std::string> gather_to_root(const std::string& mine) { return gather(mine, false); }
std::vector<std::string> all_gather(const std::string& mine) { return gather(mine, true); }

}  // namespace grevit::parallel
