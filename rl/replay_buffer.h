// grevit::rl — a fixed-memory ring buffer of transitions for masked discrete-action problems.
//
// One transition: observation s (obs_size floats), the feasibility mask of s, the action taken,
// the reward, the next observation s', the feasibility mask of s', and done. The mask of s is
// stored as well as the brief's next mask: the actor loss on a sampled s needs its feasible set,
// and rl/ cannot recompute it from an observation it knows nothing about. Masks are bit-packed
// (1 bit per action, 64-bit words); observations are float. Every byte is allocated once, in the
// constructor; add() overwrites the oldest transition when the buffer is full.
//
// Indices returned by sample() are slot numbers in [0, size()); they stay valid until the slot
// is overwritten by a later add().
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "tensor/random.h"
#include "tensor/tensor.h"

namespace grevit::rl {

class ReplayBuffer {
 public:
  ReplayBuffer(int64_t capacity, int64_t obs_size, int64_t num_actions);

  // Masks: entry != 0 means feasible. Spans must have obs_size / num_actions entries.
  void add(std::span<const float> obs, std::span<const float> mask, int64_t action, float reward,
           std::span<const float> next_obs, std::span<const float> next_mask, bool done);

  int64_t size() const { return size_; }
  int64_t capacity() const { return capacity_; }
  int64_t obs_size() const { return obs_size_; }
  int64_t num_actions() const { return num_actions_; }
  int64_t total_added() const { return total_added_; }  // over the buffer's life (survives save/load)
  // The slot the next add() writes.
  int64_t next_slot() const { return head_; }
  bool empty() const { return size_ == 0; }
  void clear();

  // `batch` slots drawn uniformly with replacement (rng.below(size())); throws if empty.
  std::vector<int64_t> sample(int64_t batch, tensor::Rng& rng) const;

  // Copies of the rows at `slots` into caller buffers (rows back to back, in slot order).
  void copy_observations(const std::vector<int64_t>& slots, float* out) const;       // [B, obs]
  void copy_next_observations(const std::vector<int64_t>& slots, float* out) const;  // [B, obs]
  void copy_masks(const std::vector<int64_t>& slots, float* out) const;              // [B, A] as 0/1
  void copy_next_masks(const std::vector<int64_t>& slots, float* out) const;         // [B, A] as 0/1
  void copy_actions(const std::vector<int64_t>& slots, int64_t* out) const;          // [B]
  void copy_rewards(const std::vector<int64_t>& slots, float* out) const;            // [B]
  void copy_dones(const std::vector<int64_t>& slots, float* out) const;              // [B] as 0/1

  struct Batch {
    tensor::Tensor observations;       // [B, obs]
    tensor::Tensor masks;              // [B, A]
    std::vector<int64_t> actions;      // [B]
    tensor::Tensor rewards;            // [B]
    tensor::Tensor next_observations;  // [B, obs]
    tensor::Tensor next_masks;         // [B, A]
    tensor::Tensor dones;              // [B]
  };
  Batch gather(const std::vector<int64_t>& slots) const;
  Batch sample_batch(int64_t batch, tensor::Rng& rng) const { return gather(sample(batch, rng)); }

  // Single-slot access (tests, debugging).
  bool mask_bit(int64_t slot, int64_t action) const;
  bool next_mask_bit(int64_t slot, int64_t action) const;
  std::span<const float> observation(int64_t slot) const;
  std::span<const float> next_observation(int64_t slot) const;
  int64_t action(int64_t slot) const;
  float reward(int64_t slot) const;
  bool done(int64_t slot) const;

  // Binary checkpoint (little-endian host layout). save() writes "<path>.tmp" and renames it onto
  // path, so a crash never leaves a half-written file under path. load() requires the file's
  // capacity, obs_size and num_actions to equal this buffer's and throws std::runtime_error naming
  // the file and the mismatched field. A truncated file (size checked against the header) or a
  // bad header/trailer is refused the same way before any slot is touched, leaving this buffer
  // unchanged; a read error or invalid action/done found while reading leaves it empty (never
  // half-loaded). Only the filled slots are written.
  void save(const std::string& path) const;
  void load(const std::string& path);

 private:
  void check_slot(int64_t slot, const char* op) const;
  void check_slots(const std::vector<int64_t>& slots, const char* op) const;
  static void pack(std::span<const float> mask, uint64_t* words, int64_t n);
  void unpack(const std::vector<uint64_t>& bits, const std::vector<int64_t>& slots, float* out) const;

  int64_t capacity_, obs_size_, num_actions_, mask_words_;
  int64_t size_ = 0, head_ = 0, total_added_ = 0;
  std::vector<float> obs_, next_obs_;
  std::vector<uint64_t> mask_, next_mask_;
  std::vector<int64_t> actions_;
  std::vector<float> rewards_;
  std::vector<uint8_t> dones_;
};

}  // namespace grevit::rl
