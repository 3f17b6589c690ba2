// ReplayBuffer: ring wrap-around, sampling determinism and uniformity, bit-packed masks,
// batches, checkpoints (round trip, atomic write, mismatch and truncation errors).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include <unistd.h>

#include "rl/replay_buffer.h"
#include "tensor/random.h"

namespace {

namespace rl = grevit::rl;
namespace fs = std::filesystem;
using grevit::tensor::Rng;

// Transition t of a buffer with obs size O and A actions: every field derived from t.
struct Tr {
  std::vector<float> obs, mask, next_obs, next_mask;
  int64_t action;
  float reward;
  bool done;
};
Tr make(int64_t t, int64_t O, int64_t A) {
  Tr r;
  Rng rng(static_cast<uint64_t>(t) * 7919 + 1);
  for (int64_t i = 0; i < O; ++i) {
    r.obs.push_back(static_cast<float>(t) + 0.001f * static_cast<float>(i));
    r.next_obs.push_back(-static_cast<float>(t) - 0.001f * static_cast<float>(i));
  }
  for (int64_t a = 0; a < A; ++a) {
    r.mask.push_back(rng.uniform() < 0.5f ? 1.0f : 0.0f);
    r.next_mask.push_back(rng.uniform() < 0.3f ? 1.0f : 0.0f);
  }
  r.action = t % A;
  r.reward = 0.5f * static_cast<float>(t);
  r.done = t % 3 == 0;
  return r;
}
void add(rl::ReplayBuffer& b, int64_t t) {
  const Tr r = make(t, b.obs_size(), b.num_actions());
  b.add(r.obs, r.mask, r.action, r.reward, r.next_obs, r.next_mask, r.done);
}
// The slot holds transition t, field by field.
void expect_slot_is(const rl::ReplayBuffer& b, int64_t slot, int64_t t) {
  const Tr r = make(t, b.obs_size(), b.num_actions());
  SCOPED_TRACE("slot " + std::to_string(slot) + " transition " + std::to_string(t));
  const auto o = b.observation(slot), no = b.next_observation(slot);
  EXPECT_EQ(std::vector<float>(o.begin(), o.end()), r.obs);
  EXPECT_EQ(std::vector<float>(no.begin(), no.end()), r.next_obs);
  EXPECT_EQ(b.action(slot), r.action);
  EXPECT_EQ(b.reward(slot), r.reward);
  EXPECT_EQ(b.done(slot), r.done);
  std::vector<float> m(static_cast<size_t>(b.num_actions())), nm(m.size());
  b.copy_masks({slot}, m.data());
  b.copy_next_masks({slot}, nm.data());
  EXPECT_EQ(m, r.mask);
  EXPECT_EQ(nm, r.next_mask);
  for (int64_t a = 0; a < b.num_actions(); ++a) {
    EXPECT_EQ(b.mask_bit(slot, a), r.mask[static_cast<size_t>(a)] != 0);
    EXPECT_EQ(b.next_mask_bit(slot, a), r.next_mask[static_cast<size_t>(a)] != 0);
  }
}

class TempDir {
 public:
  TempDir() : path_(fs::temp_directory_path() / ("grevit_rl_test_" + std::to_string(::getpid()))) {
    fs::create_directories(path_);
  }
  ~TempDir() { fs::remove_all(path_); }
  std::string file(const std::string& name) const { return (path_ / name).string(); }

 private:
  fs::path path_;
};

TEST(ReplayBuffer, AddWrapsAroundOverwritingTheOldest) {
  rl::ReplayBuffer b(5, 3, 70);
  EXPECT_TRUE(b.empty());
  EXPECT_EQ(b.capacity(), 5);
  for (int64_t t = 0; t < 3; ++t) add(b, t);
  EXPECT_EQ(b.size(), 3);
  EXPECT_EQ(b.next_slot(), 3);
  for (int64_t t = 3; t < 8; ++t) add(b, t);
  EXPECT_EQ(b.size(), 5);
  EXPECT_EQ(b.total_added(), 8);
  EXPECT_EQ(b.next_slot(), 3);
  // Slots 0..2 hold 5, 6, 7; slots 3, 4 still hold 3, 4.
  for (int64_t s = 0; s < 5; ++s) expect_slot_is(b, s, s < 3 ? s + 5 : s);
  EXPECT_THROW(b.observation(5), std::out_of_range);
}

TEST(ReplayBuffer, MasksRoundTripAcrossWordBoundaries) {
  for (int64_t A : {1, 63, 64, 65, 130, 600}) {
    rl::ReplayBuffer b(4, 2, A);
    for (int64_t t = 0; t < 6; ++t) add(b, t);
    for (int64_t s = 0; s < 4; ++s) expect_slot_is(b, s, s < 2 ? s + 4 : s);
  }
}

TEST(ReplayBuffer, SamplingIsDeterministicUniformAndWithReplacement) {
  rl::ReplayBuffer b(50, 2, 4);
  for (int64_t t = 0; t < 20; ++t) add(b, t);
  Rng r1(42), r2(42), r3(43);
  const auto s1 = b.sample(1000, r1), s2 = b.sample(1000, r2), s3 = b.sample(1000, r3);
  EXPECT_EQ(s1, s2);
  EXPECT_NE(s1, s3);
  // Same Rng state -> same indices, after saving and restoring the state.
  const Rng::State st = r1.state();
  const auto next = b.sample(10, r1);
  r1.set_state(st);
  EXPECT_EQ(b.sample(10, r1), next);
  // Only filled slots, each about equally often; duplicates occur (with replacement).
  std::vector<int> count(20, 0);
  Rng r4(7);
  for (int64_t s : b.sample(40000, r4)) {
    ASSERT_GE(s, 0);
    ASSERT_LT(s, 20);
    ++count[static_cast<size_t>(s)];
  }
  for (int c : count) EXPECT_NEAR(c, 2000, 200);
  const auto small = b.sample(30, r4);
  EXPECT_LT(std::set<int64_t>(small.begin(), small.end()).size(), small.size());

  rl::ReplayBuffer empty(3, 1, 1);
  EXPECT_THROW(empty.sample(1, r1), std::logic_error);
}

TEST(ReplayBuffer, GatherBuildsBatchTensors) {
  const int64_t O = 4, A = 67;
  rl::ReplayBuffer b(10, O, A);
  for (int64_t t = 0; t < 7; ++t) add(b, t);
  const std::vector<int64_t> slots{6, 0, 6, 3};
  const rl::ReplayBuffer::Batch batch = b.gather(slots);
  EXPECT_EQ(batch.observations.shape(), (grevit::tensor::Shape{4, O}));
  EXPECT_EQ(batch.next_masks.shape(), (grevit::tensor::Shape{4, A}));
  EXPECT_EQ(batch.rewards.shape(), (grevit::tensor::Shape{4}));
  for (size_t i = 0; i < slots.size(); ++i) {
    const Tr r = make(slots[i], O, A);
    for (int64_t j = 0; j < O; ++j) {
      EXPECT_EQ(batch.observations.data()[static_cast<int64_t>(i) * O + j], r.obs[static_cast<size_t>(j)]);
      EXPECT_EQ(batch.next_observations.data()[static_cast<int64_t>(i) * O + j], r.next_obs[static_cast<size_t>(j)]);
    }
    for (int64_t a = 0; a < A; ++a) {
      EXPECT_EQ(batch.masks.data()[static_cast<int64_t>(i) * A + a], r.mask[static_cast<size_t>(a)]);
      EXPECT_EQ(batch.next_masks.data()[static_cast<int64_t>(i) * A + a], r.next_mask[static_cast<size_t>(a)]);
    }
    EXPECT_EQ(batch.actions[i], r.action);
    EXPECT_EQ(batch.rewards.data()[i], r.reward);
    EXPECT_EQ(batch.dones.data()[i], r.done ? 1.0f : 0.0f);
  }
  EXPECT_THROW(b.gather({7}), std::out_of_range);
  Rng r1(3), r2(3);
  EXPECT_EQ(b.sample_batch(5, r1).actions, b.gather(b.sample(5, r2)).actions);
}

TEST(ReplayBuffer, AddRejectsWrongSizesAndActions) {
  rl::ReplayBuffer b(3, 2, 4);
  const std::vector<float> o(2), m(4), bad(3);
  EXPECT_THROW(b.add(bad, m, 0, 0, o, m, false), std::invalid_argument);
  EXPECT_THROW(b.add(o, bad, 0, 0, o, m, false), std::invalid_argument);
  EXPECT_THROW(b.add(o, m, 0, 0, bad, m, false), std::invalid_argument);
  EXPECT_THROW(b.add(o, m, 0, 0, o, bad, false), std::invalid_argument);
  EXPECT_THROW(b.add(o, m, 4, 0, o, m, false), std::out_of_range);
  EXPECT_THROW(b.add(o, m, -1, 0, o, m, false), std::out_of_range);
  EXPECT_EQ(b.size(), 0);
  EXPECT_THROW(rl::ReplayBuffer(0, 1, 1), std::invalid_argument);
}

TEST(ReplayBuffer, SaveLoadRoundTripPartialAndWrapped) {
  TempDir dir;
  for (int64_t n : {0, 4, 13}) {
    const std::string path = dir.file("rb_" + std::to_string(n) + ".bin");
    rl::ReplayBuffer a(9, 5, 130);
    for (int64_t t = 0; t < n; ++t) add(a, t);
    a.save(path);
    EXPECT_TRUE(fs::exists(path));
    EXPECT_FALSE(fs::exists(path + ".tmp"));
    rl::ReplayBuffer b(9, 5, 130);
    add(b, 100);  // overwritten by the load
    b.load(path);
    EXPECT_EQ(b.size(), a.size());
    EXPECT_EQ(b.next_slot(), a.next_slot());
    EXPECT_EQ(b.total_added(), a.total_added());
    for (int64_t s = 0; s < a.size(); ++s) expect_slot_is(b, s, n <= 9 ? s : (s < n - 9 ? s + 9 : s));
    // Both continue identically, and sample identically.
    add(a, 50);
    add(b, 50);
    const int64_t last = (a.next_slot() + a.capacity() - 1) % a.capacity();
    expect_slot_is(b, last, 50);
    Rng r1(1), r2(1);
    EXPECT_EQ(a.sample(20, r1), b.sample(20, r2));
  }
}

TEST(ReplayBuffer, LoadRefusesMismatchedBuffersNamingFileAndField) {
  TempDir dir;
  const std::string path = dir.file("rb.bin");
  rl::ReplayBuffer a(8, 5, 20);
  for (int64_t t = 0; t < 3; ++t) add(a, t);
  a.save(path);
  auto expect_error = [&](rl::ReplayBuffer& b, const std::string& field) {
    try {
      b.load(path);
      ADD_FAILURE() << "no throw for " << field;
    } catch (const std::runtime_error& e) {
      const std::string msg = e.what();
      EXPECT_NE(msg.find(path), std::string::npos) << msg;
      EXPECT_NE(msg.find(field), std::string::npos) << msg;
    }
  };
  rl::ReplayBuffer other_obs(8, 6, 20), other_actions(8, 5, 21), other_capacity(9, 5, 20);
  add(other_obs, 1);
  expect_error(other_obs, "obs_size");
  expect_error(other_actions, "num_actions");
  expect_error(other_capacity, "capacity");
  EXPECT_EQ(other_obs.size(), 1);  // untouched
  rl::ReplayBuffer missing(8, 5, 20);
  EXPECT_THROW(missing.load(dir.file("nope.bin")), std::runtime_error);
}

TEST(ReplayBuffer, LoadDetectsTruncationAndCorruption) {
  TempDir dir;
  const std::string path = dir.file("rb.bin");
  rl::ReplayBuffer a(8, 5, 20);
  for (int64_t t = 0; t < 6; ++t) add(a, t);
  a.save(path);
  const auto full = fs::file_size(path);
  rl::ReplayBuffer b(8, 5, 20);
  add(b, 77);
  for (uintmax_t cut : {full - 1, full - 9, full / 2, uintmax_t{20}, uintmax_t{0}}) {
    fs::copy_file(path, path + ".cut", fs::copy_options::overwrite_existing);
    fs::resize_file(path + ".cut", cut);
    try {
      b.load(path + ".cut");
      ADD_FAILURE() << "no throw at " << cut << " bytes";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find("truncated"), std::string::npos) << e.what();
    }
    ASSERT_EQ(b.size(), 1);  // unchanged
    expect_slot_is(b, 0, 77);
  }
  {  // Trailing garbage, bad magic, bad trailer.
    fs::copy_file(path, path + ".x", fs::copy_options::overwrite_existing);
    std::ofstream(path + ".x", std::ios::app | std::ios::binary) << "junk";
    EXPECT_THROW(b.load(path + ".x"), std::runtime_error);
    std::fstream f(path + ".x", std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(0);
    f.write("NOTMAGIC", 8);
    f.close();
    fs::resize_file(path + ".x", full);
    EXPECT_THROW(b.load(path + ".x"), std::runtime_error);
    fs::copy_file(path, path + ".y", fs::copy_options::overwrite_existing);
    std::fstream g(path + ".y", std::ios::in | std::ios::out | std::ios::binary);
    g.seekp(static_cast<std::streamoff>(full - 3));
    g.write("XYZ", 3);
    g.close();
    EXPECT_THROW(b.load(path + ".y"), std::runtime_error);
  }
  EXPECT_EQ(b.size(), 1);
  b.load(path);  // the intact file still loads
  EXPECT_EQ(b.size(), 6);
}

}  // namespace
