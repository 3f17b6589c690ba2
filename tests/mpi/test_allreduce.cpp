// The deterministic all-reduce and the collectives of parallel/world.h, run as an MPI job by ctest
// (mpirun -np 2 and -np 3: with three ranks the order of a float sum shows in its bits).
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "parallel/world.h"

namespace grevit::parallel {
namespace {

// Rank r's value at index i: magnitudes spread over many binades, so that summing in another
// order than rank order changes the bits of many sums.
float value_of(int rank, size_t i) {
  uint64_t h = (static_cast<uint64_t>(rank) + 1) * 0x9E3779B97F4A7C15ull ^ (i * 0xBF58476D1CE4E5B9ull);
  h ^= h >> 31;
  h *= 0x94D049BB133111EBull;
  h ^= h >> 29;
  const float mantissa = static_cast<float>(h & 0xFFFFFF) / static_cast<float>(0x1000000) - 0.5f;
  const int exponent = static_cast<int>((h >> 24) % 40) - 20;
  return std::ldexp(mantissa, exponent);
}

std::vector<float> rank_buffer(int rank, size_t n) {
  std::vector<float> v(n);
  for (size_t i = 0; i < n; ++i) v[i] = value_of(rank, i);
  return v;
}

// What one process computes: the N buffers summed in rank order.
std::vector<float> one_process_sum(int ranks, size_t n) {
  std::vector<float> s = rank_buffer(0, n);
  for (int r = 1; r < ranks; ++r) {
    const std::vector<float> b = rank_buffer(r, n);
    for (size_t i = 0; i < n; ++i) s[i] += b[i];
  }
  return s;
}

TEST(AllReduce, RunsAsAnMpiJob) {
  // ctest starts this program under mpirun with several ranks: a one-rank world means MPI was
  // not started, and every other test would pass trivially.
  EXPECT_TRUE(built_with_mpi());
  EXPECT_GE(world().size, 2);
}

TEST(AllReduce, EqualsTheSumInRankOrderComputedOnOneRank) {
  const World& w = world();
  // Buckets of 1000 floats split unevenly into N chunks, a last bucket cut short, one float
  // (chunks of zero floats on every rank but the first), and the default bucket.
  for (const auto& [n, bucket] : std::vector<std::pair<size_t, size_t>>{
           {100003, 1000}, {1, 1000}, {7, 3}, {300001, kDefaultBucketFloats}}) {
    std::vector<float> data = rank_buffer(w.rank, n);
    allreduce_sum(data.data(), n, nullptr, bucket);
    const std::vector<float> expected = one_process_sum(w.size, n);
    EXPECT_EQ(std::memcmp(data.data(), expected.data(), n * sizeof(float)), 0) << "n = " << n << ", bucket " << bucket;
  }
}

TEST(AllReduce, SumOrderMatters) {
  // The test above would not see another order if the values summed the same in any order.
  const World& w = world();
  if (w.size < 3) GTEST_SKIP() << "two floats sum to the same bits in either order";
  const size_t n = 10000;
  std::vector<float> reversed = rank_buffer(w.size - 1, n);
  for (int r = w.size - 2; r >= 0; --r) {
    const std::vector<float> b = rank_buffer(r, n);
    for (size_t i = 0; i < n; ++i) reversed[i] += b[i];
  }
  const std::vector<float> in_order = one_process_sum(w.size, n);
  size_t differ = 0;
  for (size_t i = 0; i < n; ++i) differ += std::memcmp(&reversed[i], &in_order[i], sizeof(float)) != 0 ? 1 : 0;
  EXPECT_GT(differ, n / 100);
}

TEST(AllReduce, EveryRankHoldsTheSameBitsRunAfterRun) {
  const World& w = world();
  const size_t n = 50000;
  std::vector<float> first = rank_buffer(w.rank, n), second = rank_buffer(w.rank, n);
  allreduce_sum(first.data(), n, nullptr, 4096);
  allreduce_sum(second.data(), n, nullptr, 4096);
  EXPECT_EQ(std::memcmp(first.data(), second.data(), n * sizeof(float)), 0);
  const std::string mine(reinterpret_cast<const char*>(first.data()), n * sizeof(float));
  const std::vector<std::string> all = all_gather(mine);
  ASSERT_EQ(all.size(), static_cast<size_t>(w.size));
  for (const auto& other : all) EXPECT_TRUE(other == mine);
}

TEST(AllReduce, CountsTheBytesOfARingAllReduce) {
  const World& w = world();
  const size_t n = 12000;  // divisible by 2 and 3: every chunk n / N
  std::vector<float> data = rank_buffer(w.rank, n);
  ReduceStats stats;
  allreduce_sum(data.data(), n, &stats, 5000);  // buckets 5000, 5000, 2000
  const auto N = static_cast<int64_t>(w.size);
  int64_t expected = 0;
  for (int64_t len : {5000, 5000, 2000}) {
    const int64_t mine = static_cast<int64_t>(share_of(static_cast<size_t>(len), w.rank, w.size).size());
    expected += 4 * ((len - mine) + mine * (N - 1));
  }
  EXPECT_EQ(stats.calls, 1);
  EXPECT_EQ(stats.bytes_sent, expected);
  EXPECT_EQ(stats.bytes_received, expected);
  EXPECT_GE(stats.seconds, 0.0);
}

TEST(AllReduce, DoublesAndIntegers) {
  const World& w = world();
  std::vector<double> d{0.1 * (w.rank + 1), 1e16, -1e16 * (w.rank == 0 ? 1 : 0)};
  allreduce_sum(d.data(), d.size());
  double s0 = 0.1, s1 = 1e16, s2 = -1e16;
  for (int r = 1; r < w.size; ++r) {
    s0 += 0.1 * (r + 1);
    s1 += 1e16;
    s2 += -0.0;
  }
  EXPECT_EQ(d[0], s0);
  EXPECT_EQ(d[1], s1);
  EXPECT_EQ(d[2], s2);
  EXPECT_EQ(allreduce_sum(int64_t{w.rank + 1}), int64_t{w.size} * (w.size + 1) / 2);
  EXPECT_EQ(allreduce_max(int64_t{w.rank}), w.size - 1);
}

TEST(Gather, RootReceivesEveryRanksTextInRankOrder) {
  const World& w = world();
  const std::string mine(static_cast<size_t>(w.rank) * 3, static_cast<char>('a' + w.rank));  // rank 0: empty
  const std::vector<std::string> all = gather_to_root(mine);
  if (w.rank != 0) {
    EXPECT_TRUE(all.empty());
    return;
  }
  ASSERT_EQ(all.size(), static_cast<size_t>(w.size));
  for (int r = 0; r < w.size; ++r)
    EXPECT_EQ(all[static_cast<size_t>(r)], std::string(static_cast<size_t>(r) * 3, static_cast<char>('a' + r)));
}

TEST(Share, SplitsContiguouslyAndCoversEveryItemOnce) {
  for (size_t n : {0, 1, 5, 64, 1001})
    for (int size : {1, 2, 3, 7}) {
      size_t next = 0;
      for (int r = 0; r < size; ++r) {
        const Share s = share_of(n, r, size);
        EXPECT_EQ(s.begin, next);
        EXPECT_LE(s.size(), n / static_cast<size_t>(size) + 1);
        EXPECT_GE(s.size(), n / static_cast<size_t>(size));
        next = s.end;
      }
      EXPECT_EQ(next, n);
    }
}

}  // namespace
}  // namespace grevit::parallel
