// The placement service's logic without HTTP (cmd_serve.cpp puts it on the wire): open bins, each
// with its own placement policy, heightmap and journal, driven one block at a time.
//
// A bin is created from a JSON request {"bin": [X, Y, Z], "orientations": 6, "policy": NAME, ...}
// (NAME any `grevit eval --policy` name; "grevit" takes "model", the name of one of the models the
// service loaded at its start, and "lookahead", "futures", "top_actions", "expansions", "q_weight",
// "exploration", "rollout_policy", read as the eval flags of the same names, so a bin plays exactly
// as `grevit eval` does). No request names a file: the service reads only the model files its
// operator listed. Each block is placed by {"block": [a, b, c], "preview": [[a, b, c], ...],
// "step": n}: the policy decides as in bpp::run_episode (the preview is shown to a policy that
// looks ahead), the decision is journalled and synced, and only then applied and answered. A
// block that fits nowhere closes the bin.
//
// Millimetres (millimetres.h, docs/millimetres.md): a create with "resolution_mm": R takes "bin" in
// millimetres (numbers) and plays floor(side / R) cells per side; every block (and preview block)
// is then in millimetres too, rounded up to whole cells. Answers give "x", "y", "z" and
// "extents" in millimetres (cells * R) and the same in cells under "cells"; describe adds
// "bin_cells" and "ratio_mm" (the boxes' own volume over the real bin's). The journal records the
// millimetres as given, and a restart converts them again to the same cells.
//
// "step" (optional) makes a placement idempotent: it is the number of blocks this bin has been
// given before. A retried request (the answer was lost, e.g. the service was killed after the
// journal write) gets the recorded answer again instead of a second placement; a step ahead of the
// bin is refused. Without "step" every request places a new block.
//
// Budgets: a planner's work per decision grows with the product of its settings (lookahead x
// top_actions x futures for the rollout planner, lookahead x top_actions x expansions for MCTS),
// each of which is range-checked alone; a create whose product exceeds max_decision_budget is
// refused. A planner's decision is also stopped after decision_timeout_s, or as soon as its
// client has gone: nothing is journalled or placed, and the bin is as before the request (an
// MCTS planner searches its next decision from a fresh tree, as after a restart).
//
// Journal: one file per bin, <journal dir>/<id>.journal (journal.h): a "create" record with the
// settings as resolved (the model's name included), then one "place" record per decision (its
// step, block and action) or a "close" record. On start the service replays every journal: the
// recorded actions are applied (not decided again) and the policy observes each placement, so
// heuristics with state (EP's points, EMS's spaces) continue exactly. A torn last line is dropped.
// The one thing not restored is an MCTS planner's search tree kept between decisions
// (planner.h, reuse_tree): after a restart its next decision searches from a fresh tree.
// A create never appends to an existing file (O_EXCL), and a create of an id whose DELETE is in
// flight is refused (409), so a DELETE can only ever remove the journal of the bin it deleted.
//
// Thread safety: any number of threads may call any method at once; one bin's requests are
// serialised by its own mutex, different bins run in parallel (the critic's forward pass is
// const and shares nothing mutable between threads).
#pragma once

#include <cstddef>
#include <functional>
#include <map>
#include <memory>
#include <random>
#include <set>
#include <shared_mutex>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "bpp/agent/network.h"
#include "bpp/items.h"

namespace grevit::service {

// A request the service refuses: an HTTP status (4xx) and a message naming what was wrong.
class RequestError : public std::runtime_error {
 public:
  RequestError(int status, const std::string& what) : std::runtime_error(what), status_(status) {}
  int status() const { return status_; }

 private:
  int status_;
};

// A model the service loads at its start, under the name requests choose it by.
struct ModelSpec {
  std::string name;  // 1 to 64 letters, digits, '.', '-', '_'
  std::string path;  // a regular file written by grevit train
};

struct ServiceConfig {
  std::string journal_dir;         // empty: no journal, bins live in memory only
  std::vector<ModelSpec> models;   // the first is the model of "grevit" bins that name none
  size_t max_bins = 10000;         // open bins at most (a create beyond: 429)
  size_t max_preview = 64;         // previewed blocks per request at most
  long max_decision_budget = 1L << 20;  // the planner settings' product per decision at most
  double decision_timeout_s = 60;       // a planner's decision stopped after this (503, nothing placed)
};

struct RecoveryReport {
  size_t bins = 0;        // bins restored from the journal
  size_t placements = 0;  // decisions replayed
  size_t torn_tails = 0;  // journals whose torn last line was dropped
  size_t dropped = 0;     // journals without a whole create record (never answered), removed
};

class BinSession;

class BinService {
 public:
  // Loads config.models, then restores every bin journalled in config.journal_dir (created when
  // missing), which it holds locked while it lives (flock on the folder itself, which no rm of
  // a file in it defeats): two services appending to one journal would interleave their
  // records. Throws bpp::InputError when a model is not a regular file or cannot be loaded, the
  // folder is locked by another service, or a journal is damaged beyond a torn last line or
  // names a model the service was not given.
  explicit BinService(ServiceConfig config);
  ~BinService();

  // POST /bins: answers {"id": ...}.
  nlohmann::json create(const nlohmann::json& request);
  // POST /bins/{id}/place. `client_gone` (may be null; called from the planner's threads) tells
  // whether the client has left: a planner's decision then stops (408, nothing placed), as it
  // does after config.decision_timeout_s (503).
  nlohmann::json place(const std::string& id, const nlohmann::json& request,
                       const std::function<bool()>& client_gone = nullptr);
  // GET /bins/{id}: settings, heightmap (X rows of Y heights), placements, ratio, closed.
  nlohmann::json describe(const std::string& id) const;
  // GET /bins: {"bins": [{"id", "policy", "placed", "ratio", "closed"}, ...]} in id order.
  nlohmann::json list() const;
  // DELETE /bins/{id}: removes the bin's journal, then forgets the bin. When the journal cannot
  // be removed the bin stays and std::runtime_error says why.
  void remove(const std::string& id);

  // The loaded models by name.
  struct Model {
    std::shared_ptr<const bpp::agent::GREViTNetwork> network;
    std::shared_ptr<const bpp::ItemDistribution> items;  // its metadata's "items", or null
    bpp::Stability stability = bpp::Stability::Zhao;      // the rule it was trained under
    std::string path;                                     // absolute, as given at the start
  };

  const RecoveryReport& recovery() const { return recovery_; }

 private:
  std::shared_ptr<BinSession> find(const std::string& id) const;
  std::string new_id();  // called with mutex_ held

  ServiceConfig config_;
  std::map<std::string, Model> models_;
  mutable std::shared_mutex mutex_;  // guards bins_, deleting_ and rng_
  std::map<std::string, std::shared_ptr<BinSession>> bins_;
  std::set<std::string> deleting_;  // ids whose DELETE is in flight: a create of one is refused
  std::mt19937_64 rng_;
  RecoveryReport recovery_;
  int lock_fd_ = -1;  // the journal folder itself, open and flock'ed while the service lives
};

}  // namespace grevit::service
