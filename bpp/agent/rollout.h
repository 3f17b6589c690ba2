// Heuristic-rollout action values: the training targets of approximate policy iteration
// (`grevit train --targets rollout`).
//
// Q^H(s, b, a) is the packing ratio still to be gained when block b is placed by action a and
// a base heuristic H (HM by default) places every later block. In training the future blocks
// are those of the episode's own sequence: one draw from the distribution of the future given
// the past, so one rollout is an unbiased sample of Q^H. All actions of a state are rolled out
// on the same future (common random numbers), so their differences carry far less noise than
// their values. A critic fitted to Q^H on every feasible action gives, greedily, one step of
// policy improvement over H (Bertsekas' rollout algorithm, learned): unlike TD targets on the
// taken action only, no action's value is left to extrapolation, which is what a greedy argmax
// over ~300 actions otherwise exploits.
#pragma once

#include <cstdint>
#include <iosfwd>
#include <limits>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "bpp/environment.h"
#include "bpp/policy.h"

namespace grevit::bpp::agent {

class GREViTAgent;

// The base policies a rollout may use: they must be stateless (decide from the heightmap alone),
// which HM, DBL and CP are. Throws InputError listing them for any other name.
std::unique_ptr<PlacementPolicy> make_rollout_policy(const std::string& name);
const std::vector<std::string>& rollout_policy_names();

// Volume placed by `policy` playing `future` in order from `state`, until a block has no feasible
// placement or the blocks run out (the environment's episode end), or the policy closes the bin
// (kNoPlacement).
long rollout_volume(PlacementPolicy& policy, State state, const Block* future, size_t count, int num_orientations);
// The same with the caller's mask buffer (6*X*Y bytes), so that many rollouts allocate nothing.
long rollout_volume_into(PlacementPolicy& policy, State state, const Block* future, size_t count,
                         int num_orientations, uint8_t* mask);

// Q^H of every action: out[a] = (b.volume() + rollout volume after a) / bin volume for every
// feasible a (mask[a] != 0), NaN elsewhere. out has 6*X*Y entries.
void rollout_action_values(PlacementPolicy& policy, const State& state, const Block& block, const uint8_t* mask,
                           const Block* future, size_t count, int num_orientations, float* out);

// The --rollout-policy name of the critic's own rollouts below (not a heuristic: make_rollout_policy
// refuses it).
inline constexpr const char* kCriticRolloutPolicy = "critic";

// Rollouts played by the critic itself, greedily (the feasible action of highest Q, the first of
// equal ones; no symmetries): the volume placed from each start state through its future, ended
// as rollout_volume ends. All starts must be in one bin. Every running rollout's next step goes
// into one batched critic call (up to max_batch states each), so thousands of short rollouts cost
// a few dozen calls; the volumes are those of one rollout at a time (the critic's output does not
// depend on the batch a state is in), on any thread count. This is the second round of policy
// iteration: the values of the critic's own greedy policy rather than of a heuristic's.
std::vector<long> critic_rollout_volumes(const GREViTAgent& agent, std::vector<State> starts,
                                         const std::vector<std::pair<const Block*, size_t>>& futures,
                                         int num_orientations, int max_batch = 128);

// A fixed-memory ring of (state, block, action values) samples for the rollout trainer: per slot
// the X*Y heights and the block's sides as bytes and the 6*X*Y values quantised to 16 bits (1/65534
// of the packing ratio; 65535 = no value), about 1.3 KB for a 10x10 bin.
class ActionValueBuffer {
 public:
  ActionValueBuffer(int64_t capacity, const Bin& bin);
  int64_t size() const { return size_; }
  int64_t capacity() const { return capacity_; }
  int64_t total_added() const { return total_added_; }
  void add(const State& state, const Block& block, const float* values);
  // Slot i: the state, the block, and the values (NaN where none).
  void get(int64_t slot, State& state, Block& block, float* values) const;
  // Atomic binary save (temporary file, then rename); load() requires the same capacity and bin
  // and throws std::runtime_error naming the file otherwise, or when it is truncated or corrupt.
  void save(const std::string& path) const;
  void load(const std::string& path);
  // The same record on a stream (several buffers follow each other in one file); `origin` names
  // the stream in errors.
  void write(std::ostream& out) const;
  void read(std::istream& in, const std::string& origin);

 private:
  int64_t capacity_;
  Bin bin_;
  int64_t row_bytes_, values_per_row_;
  int64_t size_ = 0, head_ = 0, total_added_ = 0;
  std::vector<uint8_t> states_;    // [capacity, X*Y + 3]
  std::vector<uint16_t> values_;   // [capacity, 6*X*Y]
};

// Several buffers (one per bin of a multi-bin run) in one file, in order, written atomically; a
// single buffer's file is the same as ActionValueBuffer::save's. load throws std::runtime_error
// naming the file when it does not hold exactly these buffers' bins and capacities.
void save_action_value_buffers(const std::string& path, const std::vector<const ActionValueBuffer*>& buffers);
void load_action_value_buffers(const std::string& path, const std::vector<ActionValueBuffer*>& buffers);

}  // namespace grevit::bpp::agent
