#include "rl/replay_buffer.h"

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <stdexcept>

#include "nn/durable_file.h"

namespace grevit::rl {

using tensor::Tensor;

namespace {

constexpr char kMagic[8] = {'G', 'R', 'V', 'T', 'R', 'P', 'B', '1'};
constexpr char kTrailer[8] = {'G', 'R', 'V', 'T', 'E', 'N', 'D', '1'};
constexpr uint32_t kVersion = 1;
constexpr uint32_t kByteOrder = 0x01020304u;

std::string str(int64_t v) { return std::to_string(v); }

[[noreturn]] void fail(const std::string& path, const std::string& what) {
  throw std::runtime_error("ReplayBuffer::load: " + path + ": " + what);
}

}  // namespace

ReplayBuffer::ReplayBuffer(int64_t capacity, int64_t obs_size, int64_t num_actions)
    : capacity_(capacity), obs_size_(obs_size), num_actions_(num_actions), mask_words_((num_actions + 63) / 64) {
  if (capacity <= 0 || obs_size <= 0 || num_actions <= 0)
    throw std::invalid_argument("ReplayBuffer: capacity (" + str(capacity) + "), obs_size (" + str(obs_size) +
                                ") and num_actions (" + str(num_actions) + ") must be positive");
  const auto c = static_cast<size_t>(capacity);
  obs_.assign(c * static_cast<size_t>(obs_size), 0.0f);
  next_obs_.assign(c * static_cast<size_t>(obs_size), 0.0f);
  mask_.assign(c * static_cast<size_t>(mask_words_), 0);
  next_mask_.assign(c * static_cast<size_t>(mask_words_), 0);
  actions_.assign(c, 0);
  rewards_.assign(c, 0.0f);
  dones_.assign(c, 0);
}

void ReplayBuffer::clear() {
  size_ = 0;
  head_ = 0;
  total_added_ = 0;
}

void ReplayBuffer::pack(std::span<const float> mask, uint64_t* words, int64_t n_words) {
  std::fill_n(words, n_words, uint64_t{0});
  for (size_t a = 0; a < mask.size(); ++a)
    if (mask[a] != 0.0f) words[a >> 6] |= uint64_t{1} << (a & 63);
}

void ReplayBuffer::add(std::span<const float> obs, std::span<const float> mask, int64_t action, float reward,
                       std::span<const float> next_obs, std::span<const float> next_mask, bool done) {
  auto check = [](std::span<const float> s, int64_t n, const char* name) {
    if (static_cast<int64_t>(s.size()) != n)
      throw std::invalid_argument(std::string("ReplayBuffer::add: ") + name + " has " + str(static_cast<int64_t>(s.size())) +
                                  " entries, expected " + str(n));
  };
  check(obs, obs_size_, "obs");
  check(next_obs, obs_size_, "next_obs");
  check(mask, num_actions_, "mask");
  check(next_mask, num_actions_, "next_mask");
  if (action < 0 || action >= num_actions_)
    throw std::out_of_range("ReplayBuffer::add: action " + str(action) + " is outside [0, " + str(num_actions_) + ")");
  const auto s = static_cast<size_t>(head_);
  std::memcpy(obs_.data() + s * static_cast<size_t>(obs_size_), obs.data(), obs.size() * sizeof(float));
  std::memcpy(next_obs_.data() + s * static_cast<size_t>(obs_size_), next_obs.data(), next_obs.size() * sizeof(float));
  pack(mask, mask_.data() + s * static_cast<size_t>(mask_words_), mask_words_);
  pack(next_mask, next_mask_.data() + s * static_cast<size_t>(mask_words_), mask_words_);
  actions_[s] = action;
  rewards_[s] = reward;
  dones_[s] = done ? 1 : 0;
  head_ = (head_ + 1) % capacity_;
  size_ = std::min(size_ + 1, capacity_);
  ++total_added_;
}

std::vector<int64_t> ReplayBuffer::sample(int64_t batch, tensor::Rng& rng) const {
  if (size_ == 0) throw std::logic_error("ReplayBuffer::sample: the buffer is empty");
  if (batch < 0) throw std::invalid_argument("ReplayBuffer::sample: negative batch size " + str(batch));
  std::vector<int64_t> out(static_cast<size_t>(batch));
  for (auto& i : out) i = static_cast<int64_t>(rng.below(static_cast<uint64_t>(size_)));
  return out;
}

void ReplayBuffer::check_slot(int64_t slot, const char* op) const {
  if (slot < 0 || slot >= size_)
    throw std::out_of_range(std::string("ReplayBuffer::") + op + ": slot " + str(slot) + " is outside [0, " +
                            str(size_) + ")");
}

void ReplayBuffer::check_slots(const std::vector<int64_t>& slots, const char* op) const {
  for (int64_t s : slots) check_slot(s, op);
}

void ReplayBuffer::copy_observations(const std::vector<int64_t>& slots, float* out) const {
  check_slots(slots, "copy_observations");
  const auto n = static_cast<size_t>(obs_size_);
  for (size_t i = 0; i < slots.size(); ++i)
    std::memcpy(out + i * n, obs_.data() + static_cast<size_t>(slots[i]) * n, n * sizeof(float));
}

void ReplayBuffer::copy_next_observations(const std::vector<int64_t>& slots, float* out) const {
  check_slots(slots, "copy_next_observations");
  const auto n = static_cast<size_t>(obs_size_);
  for (size_t i = 0; i < slots.size(); ++i)
    std::memcpy(out + i * n, next_obs_.data() + static_cast<size_t>(slots[i]) * n, n * sizeof(float));
}

void ReplayBuffer::unpack(const std::vector<uint64_t>& bits, const std::vector<int64_t>& slots, float* out) const {
  const auto A = static_cast<size_t>(num_actions_);
  for (size_t i = 0; i < slots.size(); ++i) {
    const uint64_t* w = bits.data() + static_cast<size_t>(slots[i]) * static_cast<size_t>(mask_words_);
    float* o = out + i * A;
    for (size_t a = 0; a < A; ++a) o[a] = static_cast<float>((w[a >> 6] >> (a & 63)) & 1u);
  }
}

void ReplayBuffer::copy_masks(const std::vector<int64_t>& slots, float* out) const {
  check_slots(slots, "copy_masks");
  unpack(mask_, slots, out);
}

void ReplayBuffer::copy_next_masks(const std::vector<int64_t>& slots, float* out) const {
  check_slots(slots, "copy_next_masks");
  unpack(next_mask_, slots, out);
}

void ReplayBuffer::copy_actions(const std::vector<int64_t>& slots, int64_t* out) const {
  check_slots(slots, "copy_actions");
  for (size_t i = 0; i < slots.size(); ++i) out[i] = actions_[static_cast<size_t>(slots[i])];
}

void ReplayBuffer::copy_rewards(const std::vector<int64_t>& slots, float* out) const {
  check_slots(slots, "copy_rewards");
  for (size_t i = 0; i < slots.size(); ++i) out[i] = rewards_[static_cast<size_t>(slots[i])];
}

void ReplayBuffer::copy_dones(const std::vector<int64_t>& slots, float* out) const {
  check_slots(slots, "copy_dones");
  for (size_t i = 0; i < slots.size(); ++i) out[i] = dones_[static_cast<size_t>(slots[i])] ? 1.0f : 0.0f;
}

ReplayBuffer::Batch ReplayBuffer::gather(const std::vector<int64_t>& slots) const {
  const auto B = static_cast<int64_t>(slots.size());
  Batch b;
  b.observations = Tensor::empty({B, obs_size_});
  b.next_observations = Tensor::empty({B, obs_size_});
  b.masks = Tensor::empty({B, num_actions_});
  b.next_masks = Tensor::empty({B, num_actions_});
  b.rewards = Tensor::empty({B});
  b.dones = Tensor::empty({B});
  b.actions.resize(slots.size());
  copy_observations(slots, b.observations.data());
  copy_next_observations(slots, b.next_observations.data());
  copy_masks(slots, b.masks.data());
  copy_next_masks(slots, b.next_masks.data());
  copy_actions(slots, b.actions.data());
  copy_rewards(slots, b.rewards.data());
  copy_dones(slots, b.dones.data());
  return b;
}

bool ReplayBuffer::mask_bit(int64_t slot, int64_t action) const {
  check_slot(slot, "mask_bit");
  if (action < 0 || action >= num_actions_) throw std::out_of_range("ReplayBuffer::mask_bit: action " + str(action));
  return (mask_[static_cast<size_t>(slot * mask_words_ + (action >> 6))] >> (action & 63)) & 1u;
}

bool ReplayBuffer::next_mask_bit(int64_t slot, int64_t action) const {
  check_slot(slot, "next_mask_bit");
  if (action < 0 || action >= num_actions_)
    throw std::out_of_range("ReplayBuffer::next_mask_bit: action " + str(action));
  return (next_mask_[static_cast<size_t>(slot * mask_words_ + (action >> 6))] >> (action & 63)) & 1u;
}

std::span<const float> ReplayBuffer::observation(int64_t slot) const {
  check_slot(slot, "observation");
  return {obs_.data() + slot * obs_size_, static_cast<size_t>(obs_size_)};
}

std::span<const float> ReplayBuffer::next_observation(int64_t slot) const {
  check_slot(slot, "next_observation");
  return {next_obs_.data() + slot * obs_size_, static_cast<size_t>(obs_size_)};
}

int64_t ReplayBuffer::action(int64_t slot) const {
  check_slot(slot, "action");
  return actions_[static_cast<size_t>(slot)];
}

float ReplayBuffer::reward(int64_t slot) const {
  check_slot(slot, "reward");
  return rewards_[static_cast<size_t>(slot)];
}

bool ReplayBuffer::done(int64_t slot) const {
  check_slot(slot, "done");
  return dones_[static_cast<size_t>(slot)] != 0;
}

// ---------------------------------------------------------------------------------------------
// File layout: magic[8], u32 version, u32 byte-order mark, i64 capacity, obs_size, num_actions,
// size, head, total_added; then for slots [0, size): observations, next observations (f32),
// masks, next masks (u64 words), actions (i64), rewards (f32), dones (u8); trailer[8].
namespace {

constexpr int64_t kHeaderBytes = 8 + 4 + 4 + 6 * 8;

int64_t data_bytes(int64_t size, int64_t obs, int64_t words) {
  return size * (2 * obs * 4 + 2 * words * 8 + 8 + 4 + 1);
}

}  // namespace

void ReplayBuffer::save(const std::string& path) const {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    if (!f) throw std::runtime_error("ReplayBuffer::save: cannot open " + tmp + " for writing");
    auto put = [&f](const void* p, size_t n) { f.write(static_cast<const char*>(p), static_cast<std::streamsize>(n)); };
    put(kMagic, 8);
    put(&kVersion, 4);
    put(&kByteOrder, 4);
    for (int64_t v : {capacity_, obs_size_, num_actions_, size_, head_, total_added_}) put(&v, 8);
    const auto n = static_cast<size_t>(size_);
    put(obs_.data(), n * static_cast<size_t>(obs_size_) * sizeof(float));
    put(next_obs_.data(), n * static_cast<size_t>(obs_size_) * sizeof(float));
    put(mask_.data(), n * static_cast<size_t>(mask_words_) * sizeof(uint64_t));
    put(next_mask_.data(), n * static_cast<size_t>(mask_words_) * sizeof(uint64_t));
    put(actions_.data(), n * sizeof(int64_t));
    put(rewards_.data(), n * sizeof(float));
    put(dones_.data(), n);
    put(kTrailer, 8);
    f.flush();
    if (!f) {
      f.close();
      std::remove(tmp.c_str());
      throw std::runtime_error("ReplayBuffer::save: writing " + tmp + " failed (disk full?)");
    }
  }
  nn::commit_file(tmp, path);  // fsync, rename, fsync the folder
}

void ReplayBuffer::load(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error("ReplayBuffer::load: cannot open " + path);
  f.seekg(0, std::ios::end);
  const auto file_bytes = static_cast<int64_t>(f.tellg());
  f.seekg(0, std::ios::beg);
  if (file_bytes < kHeaderBytes + 8)
    fail(path, "truncated: " + str(file_bytes) + " bytes, shorter than the header");

  char magic[8];
  uint32_t version = 0, order = 0;
  int64_t h[6];
  f.read(magic, 8);
  f.read(reinterpret_cast<char*>(&version), 4);
  f.read(reinterpret_cast<char*>(&order), 4);
  f.read(reinterpret_cast<char*>(h), sizeof(h));
  if (!f) fail(path, "cannot read the header");
  if (std::memcmp(magic, kMagic, 8) != 0) fail(path, "not a grevit replay buffer file (bad magic)");
  if (order != kByteOrder) fail(path, "written on a machine of another byte order");
  if (version != kVersion) fail(path, "format version " + std::to_string(version) + ", expected " + std::to_string(kVersion));
  const int64_t capacity = h[0], obs = h[1], actions = h[2], size = h[3], head = h[4], total = h[5];
  auto field = [&](const char* name, int64_t in_file, int64_t here) {
    if (in_file != here)
      fail(path, std::string(name) + " is " + str(in_file) + " in the file but " + str(here) + " in this buffer");
  };
  field("obs_size", obs, obs_size_);
  field("num_actions", actions, num_actions_);
  field("capacity", capacity, capacity_);
  if (size < 0 || size > capacity_ || head < 0 || head >= capacity_ || (size < capacity_ && head != size) ||
      total < size)
    fail(path, "corrupt header (size " + str(size) + ", head " + str(head) + ", total_added " + str(total) + ")");
  const int64_t expected = kHeaderBytes + data_bytes(size, obs_size_, mask_words_) + 8;
  if (file_bytes < expected)
    fail(path, "truncated: " + str(file_bytes) + " bytes, expected " + str(expected));
  if (file_bytes > expected) fail(path, "trailing data: " + str(file_bytes) + " bytes, expected " + str(expected));
  {  // The trailer before touching this buffer's memory.
    char trailer[8];
    f.seekg(expected - 8, std::ios::beg);
    f.read(trailer, 8);
    if (!f || std::memcmp(trailer, kTrailer, 8) != 0) fail(path, "bad trailer (corrupt file)");
    f.seekg(kHeaderBytes, std::ios::beg);
  }

  auto get = [&f](void* p, size_t n) { f.read(static_cast<char*>(p), static_cast<std::streamsize>(n)); };
  const auto n = static_cast<size_t>(size);
  get(obs_.data(), n * static_cast<size_t>(obs_size_) * sizeof(float));
  get(next_obs_.data(), n * static_cast<size_t>(obs_size_) * sizeof(float));
  get(mask_.data(), n * static_cast<size_t>(mask_words_) * sizeof(uint64_t));
  get(next_mask_.data(), n * static_cast<size_t>(mask_words_) * sizeof(uint64_t));
  get(actions_.data(), n * sizeof(int64_t));
  get(rewards_.data(), n * sizeof(float));
  get(dones_.data(), n);
  bool ok = static_cast<bool>(f);
  for (size_t i = 0; ok && i < n; ++i) ok = actions_[i] >= 0 && actions_[i] < num_actions_ && dones_[i] <= 1;
  if (!ok) {
    clear();  // the contents were partly overwritten: leave the buffer empty, never half-loaded
    fail(path, "corrupt data (read error or out-of-range action/done); the buffer was cleared");
  }
  size_ = size;
  head_ = head;
  total_added_ = total;
}

}  // namespace grevit::rl
