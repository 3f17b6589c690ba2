#include "bpp/agent/rollout.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <stdexcept>
#include <utility>

#include "bpp/agent/agent.h"
#include "bpp/heuristics.h"
#include "nn/durable_file.h"
#include "tensor/parallel.h"

namespace grevit::bpp::agent {

const std::vector<std::string>& rollout_policy_names() {
  static const std::vector<std::string> names{"hm-full", "hm", "dbl-full", "dbl", "cp"};
  return names;
}

std::unique_ptr<PlacementPolicy> make_rollout_policy(const std::string& name) {
  for (const auto& n : rollout_policy_names())
    if (n == name) return make_heuristic(name);
  std::string valid;
  for (const auto& n : rollout_policy_names()) valid += (valid.empty() ? "" : ", ") + n;
  throw InputError("rollout policy '" + name + "': expected one of " + valid +
                   " (a heuristic that decides from the heightmap alone; grevit train's rollout targets also take " +
                   kCriticRolloutPolicy + ", the critic itself played greedily)");
}

long rollout_volume_into(PlacementPolicy& policy, State state, const Block* future, size_t count,
                         int num_orientations, uint8_t* mask) {
  long volume = 0;
  for (size_t i = 0; i < count; ++i) {
    if (feasibility_mask(state, future[i], num_orientations, mask) == 0) break;
    const int a = policy.choose(state, future[i], mask);
    if (a == kNoPlacement) break;  // the rollout policy closes the bin
    const Action act = decode_action(state.bin, a);
    apply_placement(state, oriented(future[i], act.o), act.x, act.y);
    volume += future[i].volume();
  }
  return volume;
}

long rollout_volume(PlacementPolicy& policy, State state, const Block* future, size_t count, int num_orientations) {
  std::vector<uint8_t> mask(static_cast<size_t>(state.bin.num_actions()));
  return rollout_volume_into(policy, std::move(state), future, count, num_orientations, mask.data());
}

void rollout_action_values(PlacementPolicy& policy, const State& state, const Block& block, const uint8_t* mask,
                           const Block* future, size_t count, int num_orientations, float* out) {
  const Bin& bin = state.bin;
  const double volume = bin.volume();
  std::vector<uint8_t> scratch(static_cast<size_t>(bin.num_actions()));
  for (int a = 0; a < bin.num_actions(); ++a) {
    if (!mask[a]) {
      out[a] = std::numeric_limits<float>::quiet_NaN();
      continue;
    }
    State after = state;
    const Action act = decode_action(bin, a);
    apply_placement(after, oriented(block, act.o), act.x, act.y);
    const long v =
        block.volume() + rollout_volume_into(policy, std::move(after), future, count, num_orientations, scratch.data());
    out[a] = static_cast<float>(static_cast<double>(v) / volume);
  }
}

std::vector<long> critic_rollout_volumes(const GREViTAgent& agent, std::vector<State> starts,
                                         const std::vector<std::pair<const Block*, size_t>>& futures,
                                         int num_orientations, int max_batch) {
  if (futures.size() != starts.size())
    throw std::invalid_argument("critic_rollout_volumes: one future per start state is needed");
  if (max_batch < 1) throw std::invalid_argument("critic_rollout_volumes: max_batch must be >= 1");
  const size_t n = starts.size();
  std::vector<long> volume(n, 0);
  if (n == 0) return volume;
  const Bin bin = starts.front().bin;
  for (const State& s : starts)
    if (!(s.bin == bin)) throw std::invalid_argument("critic_rollout_volumes: the start states are in different bins");
  const size_t A = static_cast<size_t>(bin.num_actions());
  std::vector<uint8_t> masks(n * A);
  std::vector<size_t> next(n, 0);  // each rollout's next block in its future
  std::vector<uint8_t> placeable(n, 0);
  std::vector<int64_t> live(n);
  for (size_t i = 0; i < n; ++i) live[i] = static_cast<int64_t>(i);
  // Each rollout is its own: its mask and its placement depend on nothing else, so the loops over
  // them may run in any order.
  const auto each_live = [&](const auto& body) {
    const int64_t m = static_cast<int64_t>(live.size());
    if (m > 1 && tensor::open_parallel_region(m >= 16)) {
#pragma omp parallel for schedule(dynamic, 4)
      for (int64_t k = 0; k < m; ++k) body(static_cast<size_t>(live[static_cast<size_t>(k)]));
    } else {
      for (int64_t k = 0; k < m; ++k) body(static_cast<size_t>(live[static_cast<size_t>(k)]));
    }
  };
  std::vector<const State*> states;
  std::vector<Block> blocks;
  std::vector<const uint8_t*> mask_rows;
  std::vector<int> chosen(n, -1);
  while (!live.empty()) {
    each_live([&](size_t i) {
      placeable[i] = next[i] < futures[i].second &&
                     feasibility_mask(starts[i], futures[i].first[next[i]], num_orientations, &masks[i * A]) > 0;
    });
    std::erase_if(live, [&](int64_t i) { return !placeable[static_cast<size_t>(i)]; });
    for (size_t b0 = 0; b0 < live.size(); b0 += static_cast<size_t>(max_batch)) {
      const size_t b1 = std::min(live.size(), b0 + static_cast<size_t>(max_batch));
      states.clear();
      blocks.clear();
      mask_rows.clear();
      for (size_t k = b0; k < b1; ++k) {
        const size_t i = static_cast<size_t>(live[k]);
        states.push_back(&starts[i]);
        blocks.push_back(futures[i].first[next[i]]);
        mask_rows.push_back(&masks[i * A]);
      }
      const tensor::Tensor q = agent.q_values(states, blocks, mask_rows);
      for (size_t k = b0; k < b1; ++k)
        chosen[static_cast<size_t>(live[k])] =
            highest_q_actions(q.data() + (k - b0) * A, mask_rows[k - b0], static_cast<int>(A), 1).front();
    }
    each_live([&](size_t i) {
      const Block& block = futures[i].first[next[i]];
      const Action act = decode_action(bin, chosen[i]);
      apply_placement(starts[i], oriented(block, act.o), act.x, act.y);
      volume[i] += block.volume();
      ++next[i];
    });
  }
  return volume;
}

// ---- ActionValueBuffer.

namespace {
constexpr uint16_t kNoValue = 65535;
constexpr float kScale = 65534.0f;
constexpr char kMagic[8] = {'G', 'R', 'V', 'A', 'V', 'B', '1', '\n'};
}  // namespace

ActionValueBuffer::ActionValueBuffer(int64_t capacity, const Bin& bin)
    : capacity_(capacity), bin_(bin), row_bytes_(bin.cells() + 3), values_per_row_(bin.num_actions()) {
  if (capacity < 1) throw std::invalid_argument("ActionValueBuffer: capacity must be >= 1");
  states_.assign(static_cast<size_t>(capacity * row_bytes_), 0);
  values_.assign(static_cast<size_t>(capacity * values_per_row_), kNoValue);
}

void ActionValueBuffer::add(const State& state, const Block& block, const float* values) {
  if (!(state.bin == bin_)) throw std::invalid_argument("ActionValueBuffer::add: state of another bin");
  uint8_t* s = &states_[static_cast<size_t>(head_ * row_bytes_)];
  std::memcpy(s, state.h.data(), static_cast<size_t>(bin_.cells()));
  s[bin_.cells()] = static_cast<uint8_t>(block.x);
  s[bin_.cells() + 1] = static_cast<uint8_t>(block.y);
  s[bin_.cells() + 2] = static_cast<uint8_t>(block.z);
  uint16_t* v = &values_[static_cast<size_t>(head_ * values_per_row_)];
  for (int64_t a = 0; a < values_per_row_; ++a) {
    const float x = values[a];
    v[a] = std::isfinite(x) ? static_cast<uint16_t>(std::lround(std::clamp(x, 0.0f, 1.0f) * kScale)) : kNoValue;
  }
  head_ = (head_ + 1) % capacity_;
  size_ = std::min(size_ + 1, capacity_);
  ++total_added_;
}

void ActionValueBuffer::get(int64_t slot, State& state, Block& block, float* values) const {
  if (slot < 0 || slot >= size_) throw std::out_of_range("ActionValueBuffer::get: slot out of range");
  state = State(bin_);
  const uint8_t* s = &states_[static_cast<size_t>(slot * row_bytes_)];
  std::memcpy(state.h.data(), s, static_cast<size_t>(bin_.cells()));
  block = {s[bin_.cells()], s[bin_.cells() + 1], s[bin_.cells() + 2]};
  const uint16_t* v = &values_[static_cast<size_t>(slot * values_per_row_)];
  for (int64_t a = 0; a < values_per_row_; ++a)
    values[a] = v[a] == kNoValue ? std::numeric_limits<float>::quiet_NaN() : static_cast<float>(v[a]) / kScale;
}

void ActionValueBuffer::write(std::ostream& f) const {
  const int64_t header[7] = {capacity_, bin_.X, bin_.Y, bin_.Z, size_, head_, total_added_};
  f.write(kMagic, sizeof kMagic);
  f.write(reinterpret_cast<const char*>(header), sizeof header);
  f.write(reinterpret_cast<const char*>(states_.data()), static_cast<std::streamsize>(size_ * row_bytes_));
  f.write(reinterpret_cast<const char*>(values_.data()),
          static_cast<std::streamsize>(size_ * values_per_row_ * static_cast<int64_t>(sizeof(uint16_t))));
  f.write(kMagic, sizeof kMagic);
}

void ActionValueBuffer::read(std::istream& f, const std::string& origin) {
  auto fail = [&](const std::string& what) {
    throw std::runtime_error("ActionValueBuffer::load: " + origin + ": " + what);
  };
  char magic[8];
  int64_t header[7];
  if (!f.read(magic, sizeof magic) || std::memcmp(magic, kMagic, sizeof magic) != 0) fail("not an action-value buffer");
  if (!f.read(reinterpret_cast<char*>(header), sizeof header)) fail("truncated header");
  if (header[0] != capacity_) fail("capacity " + std::to_string(header[0]) + ", expected " + std::to_string(capacity_));
  if (header[1] != bin_.X || header[2] != bin_.Y || header[3] != bin_.Z)
    fail("made for another bin than " + to_string(bin_));
  const int64_t size = header[4], head = header[5];
  if (size < 0 || size > capacity_ || head < 0 || head >= capacity_ || header[6] < size) fail("corrupt header");
  std::vector<uint8_t> states(states_.size(), 0);
  std::vector<uint16_t> values(values_.size(), kNoValue);
  f.read(reinterpret_cast<char*>(states.data()), static_cast<std::streamsize>(size * row_bytes_));
  f.read(reinterpret_cast<char*>(values.data()),
         static_cast<std::streamsize>(size * values_per_row_ * static_cast<int64_t>(sizeof(uint16_t))));
  if (!f.read(magic, sizeof magic) || std::memcmp(magic, kMagic, sizeof magic) != 0) fail("truncated or corrupt");
  states_ = std::move(states);
  values_ = std::move(values);
  size_ = size;
  head_ = head;
  total_added_ = header[6];
}

void save_action_value_buffers(const std::string& path, const std::vector<const ActionValueBuffer*>& buffers) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    if (!f) throw std::runtime_error("ActionValueBuffer::save: cannot open " + tmp + " for writing");
    for (const ActionValueBuffer* b : buffers) b->write(f);
    f.flush();
    if (!f) throw std::runtime_error("ActionValueBuffer::save: writing " + tmp + " failed (disk full?)");
  }
  nn::commit_file(tmp, path);  // fsync, rename, fsync the folder
}

void load_action_value_buffers(const std::string& path, const std::vector<ActionValueBuffer*>& buffers) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error("ActionValueBuffer::load: " + path + ": cannot open");
  for (ActionValueBuffer* b : buffers) b->read(f, path);
  if (f.peek() != std::char_traits<char>::eof())
    throw std::runtime_error("ActionValueBuffer::load: " + path + ": holds more buffers than the " +
                             std::to_string(buffers.size()) + " expected (made with other --episode-bins?)");
}

void ActionValueBuffer::save(const std::string& path) const { save_action_value_buffers(path, {this}); }

void ActionValueBuffer::load(const std::string& path) { load_action_value_buffers(path, {this}); }

}  // namespace grevit::bpp::agent
