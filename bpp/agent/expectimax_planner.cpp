#include "bpp/agent/expectimax_planner.h"

#include <algorithm>
#include <limits>
#include <map>
#include <stdexcept>

#include "bpp/agent/agent.h"
#include "bpp/agent/augmentation.h"
#include "bpp/agent/decision_seed.h"
#include "bpp/rng.h"
#include "bpp/sequences.h"

namespace grevit::bpp::agent {

void ExpectimaxPlannerConfig::validate() const {
  auto bad = [](const std::string& what) { throw InputError("grevit-plan: " + what); };
  if (lookahead < 1 || lookahead > 64) bad("lookahead " + std::to_string(lookahead) + " is not in 1..64");
  if (candidates < 1) bad("candidates " + std::to_string(candidates) + " must be >= 1");
  if (futures < 1) bad("futures " + std::to_string(futures) + " must be >= 1");
  if (depth < 1 || depth > 64) bad("depth " + std::to_string(depth) + " is not in 1..64");
  if (symmetries < 1 || symmetries > kNumSymmetries)
    bad("symmetries " + std::to_string(symmetries) + " is not in 1.." + std::to_string(kNumSymmetries));
  if (beam < 1 || beam > 64) bad("beam " + std::to_string(beam) + " is not in 1..64");
  if (leaf_symmetries < 1 || leaf_symmetries > kNumSymmetries)
    bad("leaf symmetries " + std::to_string(leaf_symmetries) + " is not in 1.." + std::to_string(kNumSymmetries));
  if (!(q_mix >= 0.0f && q_mix <= 1.0f)) bad("Q mix " + std::to_string(q_mix) + " is not in [0, 1]");
}

ExpectimaxPlannerConfig ExpectimaxPlannerConfig::for_lookahead(int k) {
  ExpectimaxPlannerConfig c;
  c.lookahead = k;
  if (k > 1) {
    // A preview of up to four blocks is followed by one sampled block (depth k); a longer one is
    // the future itself (depth k - 1). Measured on validation (docs/planning.md, the mean over
    // Random / CUT-1 / CUT-2): the sampled block gained 0.015 at k = 2, 0.004 at k = 3, 0.002 at
    // k = 4 and 0.013 at k = 5 (2.5 to 5 times the time of the preview alone, which is cheap
    // there), and at k = 8 0.001, within the noise, for 1.7 times the time.
    c.depth = k <= kLongestLookaheadThatSamples ? k : k - 1;
    c.candidates = 8;
    c.leaf_symmetries = 2;
  }
  return c;
}

ExpectimaxPlanner::ExpectimaxPlanner(std::shared_ptr<const GREViTNetwork> critic, ExpectimaxPlannerConfig config)
    : critic_(std::move(critic)), config_(std::move(config)) {
  if (!critic_) throw std::invalid_argument("ExpectimaxPlanner: no critic");
  config_.validate();
}

void ExpectimaxPlanner::reset(const Bin&, int num_orientations) {
  num_orientations_ = num_orientations;
  upcoming_.clear();
  decisions_ = 0;
}

void ExpectimaxPlanner::preview(const Block* upcoming, size_t count) { upcoming_.assign(upcoming, upcoming + count); }

namespace {

// The block's sides in one order shared by every block with the same offered orientations (all
// six: sorted; two: x and y sorted; one: as it is): such blocks have the same feasible oriented
// placements, so the critic values them the same.
Block canonical(Block b, int num_orientations) {
  if (num_orientations >= kNumOrientations) {
    int s[3] = {b.x, b.y, b.z};
    std::sort(s, s + 3);
    b.x = s[0], b.y = s[1], b.z = s[2];
  } else if (num_orientations == 2) {
    if (b.x > b.y) std::swap(b.x, b.y);
  }
  return b;
}

// n i.i.d. blocks of the built-in Random distribution: the first n of generate_random(bin, seed).
std::vector<Block> random_blocks(const Bin& bin, uint64_t seed, size_t n) {
  const int smax = max_block_side(bin);
  Rng rng(seed);
  std::vector<Block> out(n);
  for (auto& b : out) {
    b.x = rng.uniform_int(2, smax);
    b.y = rng.uniform_int(2, smax);
    b.z = rng.uniform_int(2, smax);
  }
  return out;
}

}  // namespace

std::vector<float> ExpectimaxPlanner::evaluate(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                                               const std::vector<const uint8_t*>& masks, int symmetries) {
  states_valued_ += static_cast<int>(states.size());
  return symmetric_q_values(*critic_, states, blocks, masks, num_orientations_, symmetries, &critic_calls_);
}

std::vector<ExpectimaxPlanner::Future> ExpectimaxPlanner::futures_for(const State& state, const Block& block) const {
  const Bin& bin = state.bin;
  const size_t horizon = static_cast<size_t>(config_.depth);
  const bool sequence_ends = upcoming_.size() < static_cast<size_t>(config_.lookahead - 1);
  std::vector<Block> known(upcoming_.begin(), upcoming_.begin() + static_cast<std::ptrdiff_t>(
                                                                        std::min(horizon, upcoming_.size())));
  // A future known to its horizon (or to the sequence's end) is played once.
  if (sequence_ends || known.size() == horizon) return {Future{known, 1.0}};
  uint64_t stream = decision_seed(config_.seed, state, block, upcoming_);
  const size_t seen = decisions_ + 1 + upcoming_.size();  // blocks of the sequence known so far
  std::map<std::vector<std::tuple<int, int, int, double>>, size_t> index;  // canonical future -> slot
  std::vector<Future> out;
  for (int f = 0; f < config_.futures; ++f) {
    const uint64_t s = splitmix64(stream);
    std::vector<Block> blocks = known;
    const size_t missing = horizon - known.size();
    std::vector<Block> tail = config_.futures_from ? config_.futures_from->future(bin, s, seen) : random_blocks(bin, s, missing);
    if (tail.size() > missing) tail.resize(missing);
    blocks.insert(blocks.end(), tail.begin(), tail.end());
    std::vector<std::tuple<int, int, int, double>> key;
    for (Block& b : blocks) {
      b = canonical(b, num_orientations_);
      key.emplace_back(b.x, b.y, b.z, b.density);
    }
    const auto [it, inserted] = index.emplace(std::move(key), out.size());
    if (inserted) out.push_back(Future{std::move(blocks), 1.0});
    else out[it->second].weight += 1.0;
  }
  return out;
}

int ExpectimaxPlanner::choose(const State& state, const Block& block, const uint8_t* feasible) {
  std::vector<uint8_t> storage;
  const uint8_t* mask = decision_mask(*critic_, state, block, feasible, storage);
  const Bin& bin = state.bin;
  const int A = bin.num_actions();
  const double bin_volume = bin.volume();
  critic_calls_ = 0;
  states_valued_ = 0;
  if (stop_ && stop_()) return kNoPlacement;
  const std::vector<float> q = evaluate({&state}, {block}, {mask}, config_.symmetries);
  std::vector<int> candidates = highest_q_actions(q.data(), mask, A, config_.candidates);
  if (candidates.empty()) return kNoPlacement;
  if (config_.q_mix >= 1.0f) {  // the critic alone decides: no futures to value
    candidate_q_.clear();
    for (int a : candidates) candidate_q_.push_back(q[static_cast<size_t>(a)]);
    values_ = candidate_q_;
    candidates_ = std::move(candidates);
    last_futures_ = 0;
    upcoming_.clear();
    ++decisions_;
    return candidates_.front();
  }
  const std::vector<Future> futures = futures_for(state, block);

  // One group per (candidate, future): the beam of at most `beam` paths it has kept, each the state
  // it has reached and the volume placed on it after the candidate's block (a fraction of the
  // bin), and the best value a finished path of it has reached.
  struct Path {
    State state;
    double gained = 0.0;
  };
  struct Group {
    std::vector<Path> paths;
    double value = -std::numeric_limits<double>::infinity();
  };
  const size_t C = candidates.size(), F = futures.size(), B = static_cast<size_t>(config_.beam);
  std::vector<Group> groups;
  groups.reserve(C * F);
  for (int a : candidates) {
    State after = state;
    const Action act = decode_action(bin, a);
    apply_placement(after, oriented(block, act.o), act.x, act.y);
    for (size_t f = 0; f < F; ++f) groups.push_back(Group{{Path{after, 0.0}}});
  }
  size_t horizon = 0;
  for (const auto& f : futures) horizon = std::max(horizon, f.blocks.size());
  auto finish = [](Group& g, double v) { g.value = std::max(g.value, v); };

  // Level by level: every open path's next block in one batched critic call; the last level adds
  // the max Q, earlier ones place: each path's `beam` actions of highest Q are its children, and
  // the group keeps the `beam` children of highest gained + Q (beam 1: the greedy placement). A
  // path whose block fits nowhere, or whose future ends, finishes with what it has gained (the
  // bin closes there); a group's value is the best of its finished paths. Futures that agree on
  // blocks 0..t (the previewed ones, which all futures share) are at the same paths after each
  // candidate, since the placements are deterministic: one group of each such set (the first
  // future of it) is evaluated and the others copy it, which changes no value (a state's Q does
  // not depend on the batch it is evaluated in) and saves the critic F - 1 evaluations per
  // candidate on every previewed level.
  std::vector<uint8_t> masks;
  std::vector<size_t> same_as(F, 0);  // the first future agreeing with this one on blocks 0..t
  struct Live {
    size_t group, path;
  };
  for (size_t t = 0; t < horizon; ++t) {
    for (size_t f = 0; f < F; ++f) {
      const size_t g = same_as[f];
      const bool agrees = g < f && t < futures[f].blocks.size() && t < futures[g].blocks.size() &&
                          futures[f].blocks[t] == futures[g].blocks[t];
      if (!agrees) same_as[f] = f;
    }
    std::vector<Live> live;
    std::vector<size_t> followers;
    masks.assign(groups.size() * B * static_cast<size_t>(A), 0);
    for (size_t p = 0; p < groups.size(); ++p) {
      Group& group = groups[p];
      const Future& fut = futures[p % F];
      if (group.paths.empty()) continue;
      if (same_as[p % F] != p % F) {
        followers.push_back(p);
        continue;
      }
      std::vector<Path> open;
      for (Path& path : group.paths) {
        uint8_t* m = masks.data() + (p * B + open.size()) * static_cast<size_t>(A);
        if (t >= fut.blocks.size() || feasibility_mask(path.state, fut.blocks[t], num_orientations_, m) == 0) {
          finish(group, path.gained);  // the future ends, or the block fits nowhere: the bin closes
          continue;
        }
        open.push_back(std::move(path));
      }
      for (size_t j = 0; j < open.size(); ++j) live.push_back({p, j});
      group.paths = std::move(open);
    }
    if (live.empty()) break;
    if (stop_ && stop_()) return kNoPlacement;  // nothing has changed yet
    std::vector<const State*> states;
    std::vector<Block> blocks;
    std::vector<const uint8_t*> mask_ptrs;
    for (const Live& l : live) {
      states.push_back(&groups[l.group].paths[l.path].state);
      blocks.push_back(futures[l.group % F].blocks[t]);
      mask_ptrs.push_back(masks.data() + (l.group * B + l.path) * static_cast<size_t>(A));
    }
    const std::vector<float> leaf_q = evaluate(states, blocks, mask_ptrs, config_.leaf_symmetries);
    // The live paths of a group are consecutive in `live`.
    for (size_t k = 0; k < live.size();) {
      const size_t p = live[k].group;
      size_t end = k;
      while (end < live.size() && live[end].group == p) ++end;
      Group& group = groups[p];
      const Block& b = blocks[k];
      if (t + 1 == futures[p % F].blocks.size()) {  // the last block: its best Q is the leaf
        for (size_t i = k; i < end; ++i) {
          const float* row = leaf_q.data() + i * static_cast<size_t>(A);
          const int best = highest_q_actions(row, mask_ptrs[i], A, 1).front();
          finish(group, group.paths[live[i].path].gained + row[best]);
        }
        group.paths.clear();
      } else {
        struct Child {
          double score;
          size_t path;
          int action;
        };
        std::vector<Child> children;
        for (size_t i = k; i < end; ++i) {
          const float* row = leaf_q.data() + i * static_cast<size_t>(A);
          const double gained = group.paths[live[i].path].gained;
          for (int a : highest_q_actions(row, mask_ptrs[i], A, static_cast<int>(B)))
            children.push_back({gained + row[a], live[i].path, a});
        }
        std::stable_sort(children.begin(), children.end(),
                         [](const Child& x, const Child& y) { return x.score > y.score; });
        if (children.size() > B) children.resize(B);
        std::vector<Path> next;
        for (size_t c = 0; c < children.size(); ++c) {
          // A path's last child takes it over (with beam 1, every path: no copy of its state).
          const Child& child = children[c];
          const bool reused = std::any_of(children.begin() + static_cast<std::ptrdiff_t>(c) + 1, children.end(),
                                          [&child](const Child& later) { return later.path == child.path; });
          Path path = reused ? Path(group.paths[child.path]) : std::move(group.paths[child.path]);
          path.gained += b.volume() / bin_volume;
          const Action act = decode_action(bin, child.action);
          apply_placement(path.state, oriented(b, act.o), act.x, act.y);
          next.push_back(std::move(path));
        }
        group.paths = std::move(next);
      }
      k = end;
    }
    for (size_t p : followers) groups[p] = groups[p - p % F + same_as[p % F]];
  }
  for (Group& group : groups) {  // paths left when the futures end before any level (an empty preview)
    for (const Path& path : group.paths) finish(group, path.gained);
    group.paths.clear();
  }

  // Values, then the decision (ties: the earlier, higher-Q candidate).
  double total_weight = 0.0;
  for (const auto& f : futures) total_weight += f.weight;
  const double reward = block.volume() / bin_volume;
  std::vector<float> values(C), candidate_q(C);
  size_t best = 0;
  double best_score = -std::numeric_limits<double>::infinity();
  for (size_t c = 0; c < C; ++c) {
    double mean = 0.0;
    for (size_t f = 0; f < F; ++f) mean += futures[f].weight * groups[c * F + f].value;
    values[c] = static_cast<float>(reward + mean / total_weight);
    candidate_q[c] = q[static_cast<size_t>(candidates[c])];
    const double score = config_.q_mix * candidate_q[c] + (1.0 - config_.q_mix) * values[c];
    if (score > best_score) best_score = score, best = c;
  }
  candidates_ = std::move(candidates);
  candidate_q_ = std::move(candidate_q);
  values_ = std::move(values);
  last_futures_ = static_cast<int>(F);
  upcoming_.clear();
  ++decisions_;
  return candidates_[best];
}

}  // namespace grevit::bpp::agent
