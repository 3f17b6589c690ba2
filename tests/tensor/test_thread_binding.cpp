// tensor::bind_threads: one CPU per OpenMP thread when the team is as large as the process's
// CPUs, nothing otherwise, and the reason said.
#include "tensor/thread_binding.h"

#include <gtest/gtest.h>
#include <omp.h>
#include <pthread.h>
#include <sched.h>

#include <cstdlib>
#include <set>
#include <string>
#include <vector>

namespace grevit::tensor {
namespace {

int cpus_of_this_process() {
  cpu_set_t mask;
  CPU_ZERO(&mask);
  if (pthread_getaffinity_np(pthread_self(), sizeof mask, &mask) != 0) return 0;
  return CPU_COUNT(&mask);
}

bool openmp_binds_by_itself() {
  for (const char* v : {"OMP_PROC_BIND", "OMP_PLACES", "GOMP_CPU_AFFINITY"})
    if (const char* s = std::getenv(v); s != nullptr && *s != '\0') return true;
  return false;
}

// Sets the thread count for one test and gives every thread of the team its starting mask back
// afterwards: the forced-ISA runs play every test of this program in one process.
class TeamOf {
 public:
  explicit TeamOf(int threads) : threads_before_(omp_get_max_threads()), threads_(threads) {
    CPU_ZERO(&mask_);
    pthread_getaffinity_np(pthread_self(), sizeof mask_, &mask_);
    omp_set_num_threads(threads);
  }
  ~TeamOf() {
#pragma omp parallel num_threads(threads_)
    pthread_setaffinity_np(pthread_self(), sizeof mask_, &mask_);
    omp_set_num_threads(threads_before_);
  }
  TeamOf(const TeamOf&) = delete;
  TeamOf& operator=(const TeamOf&) = delete;

 private:
  int threads_before_, threads_;
  cpu_set_t mask_;
};

// The tests that bind: they need two CPUs, and OpenMP's own binding variables unset.
class ThreadBindingHere : public ::testing::Test {
 protected:
  void SetUp() override {
    if (cpus_of_this_process() < 2) GTEST_SKIP() << "one CPU";
    if (openmp_binds_by_itself()) GTEST_SKIP() << "OpenMP's binding variables are set";
  }
};

TEST(ThreadBinding, NamesAreParsedAndABadOneIsRefused) {
  EXPECT_EQ(parse_thread_binding("auto"), ThreadBinding::automatic);
  EXPECT_EQ(parse_thread_binding("on"), ThreadBinding::on);
  EXPECT_EQ(parse_thread_binding("off"), ThreadBinding::off);
  for (ThreadBinding b : {ThreadBinding::automatic, ThreadBinding::on, ThreadBinding::off})
    EXPECT_EQ(parse_thread_binding(thread_binding_name(b)), b);
  try {
    parse_thread_binding("yes");
    FAIL() << "accepted 'yes'";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'yes': expected auto, on or off"), std::string::npos) << e.what();
  }
}

TEST(ThreadBinding, TheEnvironmentVariableChoosesAndABadValueIsNamed) {
  unsetenv("GREVIT_BIND_THREADS");
  EXPECT_EQ(thread_binding_from_environment(ThreadBinding::on), ThreadBinding::on);
  setenv("GREVIT_BIND_THREADS", "off", 1);
  EXPECT_EQ(thread_binding_from_environment(ThreadBinding::on), ThreadBinding::off);
  setenv("GREVIT_BIND_THREADS", "sometimes", 1);
  try {
    thread_binding_from_environment(ThreadBinding::on);
    FAIL() << "accepted 'sometimes'";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("GREVIT_BIND_THREADS 'sometimes'"), std::string::npos) << e.what();
  }
  unsetenv("GREVIT_BIND_THREADS");
}

TEST_F(ThreadBindingHere, EachThreadGetsItsOwnCpuAndTheMasterKeepsItsOwn) {
  TeamOf team(2);
  const ThreadBindingResult r = bind_threads(ThreadBinding::on);
  ASSERT_TRUE(r.bound) << r.reason;
  ASSERT_EQ(r.cpus.size(), 2u);
  EXPECT_NE(r.cpus[0], r.cpus[1]);
  EXPECT_EQ(sched_getcpu(), r.cpus[0]);  // bound to it, so still on it
  std::vector<int> count(2, 0), cpu(2, -1);
#pragma omp parallel num_threads(2)
  {
    cpu_set_t mask;
    CPU_ZERO(&mask);
    pthread_getaffinity_np(pthread_self(), sizeof mask, &mask);
    const int t = omp_get_thread_num();
    count[static_cast<size_t>(t)] = CPU_COUNT(&mask);
    for (int c = 0; c < CPU_SETSIZE; ++c)
      if (CPU_ISSET(c, &mask)) cpu[static_cast<size_t>(t)] = c;
  }
  // The next region of the same size runs on the threads just bound, each on its own CPU.
  for (size_t t = 0; t < 2; ++t) {
    EXPECT_EQ(count[t], 1) << "thread " << t;
    EXPECT_EQ(cpu[t], r.cpus[t]) << "thread " << t;
  }
}

TEST_F(ThreadBindingHere, AutomaticBindsOnlyATeamAsLargeAsTheCpus) {
  const int cpus = cpus_of_this_process();
  {
    TeamOf team(1);
    const ThreadBindingResult r = bind_threads(ThreadBinding::on);
    EXPECT_FALSE(r.bound);
    EXPECT_EQ(r.reason, "one thread");
  }
  {
    TeamOf team(cpus + 1);
    const ThreadBindingResult r = bind_threads(ThreadBinding::on);
    EXPECT_FALSE(r.bound);
    EXPECT_NE(r.reason.find("no CPU of its own"), std::string::npos) << r.reason;
  }
  {
    TeamOf team(cpus);
    EXPECT_FALSE(bind_threads(ThreadBinding::off).bound);
    const ThreadBindingResult r = bind_threads(ThreadBinding::automatic);
    EXPECT_TRUE(r.bound) << r.reason;
    EXPECT_EQ(r.cpus.size(), static_cast<size_t>(cpus));
    EXPECT_EQ(std::set<int>(r.cpus.begin(), r.cpus.end()).size(), static_cast<size_t>(cpus));
  }
  if (cpus >= 3) {
    TeamOf team(2);
    const ThreadBindingResult r = bind_threads(ThreadBinding::automatic);
    EXPECT_FALSE(r.bound);
    EXPECT_NE(r.reason.find("left to the kernel"), std::string::npos) << r.reason;
  }
}

TEST_F(ThreadBindingHere, OpenMPsOwnBindingVariablesAreLeftToOpenMP) {
  TeamOf team(2);
  setenv("OMP_PLACES", "cores", 1);
  const ThreadBindingResult r = bind_threads(ThreadBinding::on);
  unsetenv("OMP_PLACES");
  EXPECT_FALSE(r.bound);
  EXPECT_NE(r.reason.find("OMP_PLACES is set"), std::string::npos) << r.reason;
}

TEST_F(ThreadBindingHere, NothingIsBoundFromInsideAParallelRegion) {
  TeamOf team(2);
  ThreadBindingResult r;
#pragma omp parallel num_threads(2)
  {
#pragma omp master
    r = bind_threads(ThreadBinding::on);
  }
  EXPECT_FALSE(r.bound);
  EXPECT_EQ(r.reason, "called inside a parallel region");
}

}  // namespace
}  // namespace grevit::tensor
