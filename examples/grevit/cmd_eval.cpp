// grevit eval: packing ratio of one or more policies on one or more sequence sets.
#include <omp.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <mutex>
#include <sstream>
#include <thread>

#include "bpp/agent/trainer.h"
#include "bpp/policy.h"
#include "bpp/sequences.h"
#include "commands.h"
#include "flags.h"
#include "millimetres.h"
#include "mpi_eval.h"
#include "parallel/world.h"
#include "policies.h"

namespace grevit::cli {

namespace {

struct SetToEval {
  std::string label;  // column title
  std::string path;
  bpp::SequenceSet sequences;
};

struct CellResult {
  double mean = 0, stddev = 0, seconds = 0;
  size_t n = 0;
  std::vector<bpp::EpisodeResult> episodes;
};

void summarise(CellResult& r) {
  double sum = 0;
  for (const auto& e : r.episodes) sum += e.ratio;
  r.mean = sum / static_cast<double>(r.n);
  double ss = 0;
  for (const auto& e : r.episodes) ss += (e.ratio - r.mean) * (e.ratio - r.mean);
  r.stddev = std::sqrt(ss / static_cast<double>(r.n));
}

// The greedy learned policy on every sequence, streamed: one batch of environments at a time,
// placements kept only when asked for (200,000 sequences then fit in a few hundred MB).
void greedy_episodes(const bpp::agent::GREViTNetwork& model, const bpp::Bin& bin, const bpp::SequenceSet& set,
                     int orientations, bool keep_placements, std::vector<bpp::EpisodeResult>& out) {
  bpp::agent::for_each_greedy_episode(model, bin, set, orientations, [&](size_t i, const bpp::Environment& e) {
    out[i].ratio = e.ratio();
    if (keep_placements) out[i].placements = e.placements();
  });
}

CellResult evaluate_here(const std::string& policy, const Flags& flags, const bpp::Bin& bin,
                         const bpp::SequenceSet& set, int orientations, int threads, bool keep_placements) {
  CellResult r;
  r.n = set.size();
  r.episodes.resize(set.size());
  const auto t0 = std::chrono::steady_clock::now();
  if (policy == "grevit" || policy == "grevit-plan") {
    const auto model = grevit_model(flags);
    if (const std::string why = model->config().cannot_read(bin); !why.empty())
      throw bpp::InputError("grevit eval: " + why);
    if (policy == "grevit" && planner_config(flags).lookahead == 1 && !uses_rollout_planner(flags)) {
      // The greedy learned policy plays the sequences in lock-step: one batched forward pass per
      // decision (threads go to the network's kernels instead of to separate episodes).
      greedy_episodes(*model, bin, set, orientations, keep_placements, r.episodes);
      r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      summarise(r);
      return r;
    }
  }
  const int nt = std::max(1, std::min<int>(threads, static_cast<int>(set.size())));
  std::vector<std::unique_ptr<bpp::PlacementPolicy>> policies;
  for (int t = 0; t < nt; ++t) policies.push_back(make_policy(policy, flags));
  std::vector<std::exception_ptr> errors(static_cast<size_t>(nt));
  // Long runs (a planner: minutes) report progress on stderr, at most every 10 s.
  std::atomic<size_t> finished{0}, next_sequence{0};
  std::mutex progress_mutex;
  auto last_report = t0;
  auto work = [&](int t) {
    // One episode per worker thread; the critic's kernels (a planner's) run single-threaded in it.
    if (nt > 1) omp_set_num_threads(1);
    try {
      // Sequences go to the workers as they come free, so a worker on a busy core plays fewer.
      for (size_t i = next_sequence++; i < set.size(); i = next_sequence++) {
        r.episodes[i] = bpp::run_episode(*policies[static_cast<size_t>(t)], bin, set[i], orientations);
        if (!keep_placements) r.episodes[i].placements.clear();
        const size_t n = ++finished;
        const auto now = std::chrono::steady_clock::now();
        std::lock_guard<std::mutex> lock(progress_mutex);
        if (now - last_report >= std::chrono::seconds(10) && n < set.size()) {
          last_report = now;
          std::cerr << "grevit eval: " << policy << ": " << n << "/" << set.size() << " sequences, "
                    << static_cast<long>(std::chrono::duration<double>(now - t0).count()) << " s\n";
        }
      }
    } catch (...) {
      errors[static_cast<size_t>(t)] = std::current_exception();
    }
  };
  if (nt == 1) {
    work(0);
  } else {
    // Each worker binds itself to its own CPU when there are as many workers as CPUs (unbound,
    // a busy neighbour on one core made the kernel stack them on the other): the workers are
    // new threads, so no other thread inherits their one-CPU masks.
    const tensor::ThreadBindingResult plan = tensor::plan_thread_binding(nt, thread_binding_flag(flags));
    std::vector<std::thread> pool;
    for (int t = 0; t < nt; ++t)
      pool.emplace_back([&, t] {
        if (plan.bound) tensor::bind_this_thread(plan.cpus[static_cast<size_t>(t)]);
        work(t);
      });
    for (auto& th : pool) th.join();
  }
  for (auto& e : errors)
    if (e) std::rethrow_exception(e);
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  summarise(r);
  return r;
}

// Under mpirun -np N each rank plays its contiguous share of the sequences and rank 0 gathers
// every result (mpi_eval.h): every policy plays each sequence alone, so the table and the
// placements are those of one process. The time is rank 0's, the gather included.
CellResult evaluate(const std::string& policy, const Flags& flags, const bpp::Bin& bin, const bpp::SequenceSet& set,
                    int orientations, int threads, bool keep_placements) {
  if (parallel::world().size == 1) return evaluate_here(policy, flags, bin, set, orientations, threads, keep_placements);
  const auto t0 = std::chrono::steady_clock::now();
  CellResult r = evaluate_here(policy, flags, bin, this_ranks_share(set), orientations, threads, keep_placements);
  r.episodes = gather_episodes(r.episodes, set.size());
  r.n = set.size();
  if (!r.episodes.empty()) summarise(r);
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

// resolution_mm > 0: coordinates and extents in millimetres (cells * resolution_mm).
void write_placements(const std::string& path, const CellResult& r, double resolution_mm) {
  std::ofstream out(path);
  if (!out) throw bpp::InputError(path + ": cannot open the placements file for writing");
  out << "sequence,step,x,y,z,dx,dy,dz\n";
  for (size_t s = 0; s < r.episodes.size(); ++s) {
    const auto& pl = r.episodes[s].placements;
    for (size_t k = 0; k < pl.size(); ++k) {
      const auto& p = pl[k];
      if (resolution_mm > 0) {
        out << s << ',' << k;
        for (int v : {p.x, p.y, p.z, p.dx, p.dy, p.dz}) out << ',' << mm_field(v, resolution_mm);
        out << '\n';
        continue;
      }
      out << s << ',' << k << ',' << p.x << ',' << p.y << ',' << p.z << ',' << p.dx << ',' << p.dy << ',' << p.dz
          << '\n';
    }
  }
  out.flush();
  if (!out) throw bpp::InputError(path + ": write failed");
}

// --placements must not name the sequence file it is computed from (it would be overwritten).
void refuse_overwriting_an_input(const std::string& placements, const std::string& sequences) {
  std::error_code ec;
  if (std::filesystem::equivalent(placements, sequences, ec))
    throw UsageError("grevit eval: --placements '" + placements + "' is the sequence file '" + sequences +
                     "' itself; write the placements to another file");
}

std::string fmt(double v, int prec) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.*f", prec, v);
  return buf;
}

}  // namespace

int eval_on_this_rank(const std::vector<std::string>& args) {
  std::vector<FlagSpec> specs{
      {"policy", "NAMES", "policy, comma list of policies, or all (cp,ep,ems,hm,dbl,hm-full,dbl-full, and grevit with "
       "--model); grevit-plan (--model: the critic planning over sampled next blocks) is not in all", true, ""},
      {"sequences", "FILE", "sequence file to evaluate on (or --data)", false, ""},
      {"data", "NAMES", "shipped set(s): random, cut1, cut2, a comma list, or all (data/NAME_XxYxZ.csv)", false, ""},
      {"bin", "X,Y,Z", "bin size", true, ""},
      {"orientations", "1|2|6", "allowed orientations", false, "6"},
      stability_flag_spec(),
      resolution_mm_flag_spec(),
      {"count", "N", "evaluate only the first N sequences of each set", false, ""},
      {"placements", "FILE", "write every placement (sequence,step,x,y,z,dx,dy,dz); one policy and one set only",
       false, ""},
      {"threads", "N", "worker threads (heuristics, grevit planners) or kernel threads (greedy grevit)", false, "1"},
      bind_threads_flag_spec("worker thread (the greedy critic's kernel threads are not bound)"),
  };
  for (auto& s : policy_flag_specs()) specs.push_back(s);
  Flags flags("eval",
              "Plays every sequence with each policy and prints the mean and std (over sequences) of the\n"
              "packing ratio, the number of sequences and the wall time, as a Markdown table (one row per\n"
              "policy, one column per set). Shipped sets are looked up in $GREVIT_DATA_DIR, ./data,\n"
              "<exe dir>/../data, <exe dir>/../../data, <exe dir>/../share/grevit/data.",
              specs);
  if (!flags.parse(args)) return 0;
  const Grid grid = grid_flags(flags);  // --bin in cells, or in millimetres with --resolution-mm
  const bpp::Bin bin = grid.bin;
  const int orient = orientations_flag(flags);
  const int threads = static_cast<int>(flags.get_int("threads", 1, 256));
  omp_set_num_threads(threads);  // the learned policy's kernels; heuristics use worker threads
  thread_binding_flag(flags);    // a bad value is refused before any work
  const long count = flags.has("count") ? flags.get_int("count", 1, 100000000) : 0;
  if (flags.has("sequences") == flags.has("data")) {
    throw UsageError("grevit eval: give exactly one of --sequences FILE or --data NAMES");
  }
  if (grid.millimetres() && flags.has("data"))
    throw UsageError("grevit eval: --resolution-mm reads --sequences FILE in millimetres; the shipped --data sets are in cells");
  std::vector<std::string> policy_list = flags.get_list("policy");
  if (policy_list.size() == 1 && policy_list[0] == "all") {
    // Every heuristic, and the learned policy when a model is given.
    policy_list = policy_names();
    std::erase(policy_list, std::string("grevit-plan"));  // a planner: seconds per sequence
    if (!flags.has("model")) std::erase(policy_list, std::string("grevit"));
  }
  for (const auto& p : policy_list) (void)make_policy(p, flags);  // validates every name up front
  const auto listed = [&policy_list](const char* name) {
    return std::find(policy_list.begin(), policy_list.end(), name) != policy_list.end();
  };
  if (listed("grevit") || listed("grevit-plan")) check_model_stability(flags, bin);
  // The planners that draw futures: the rollout planner and grevit-plan.
  const bool plans_by_rollouts = (listed("grevit") && uses_rollout_planner(flags)) || listed("grevit-plan");
  if (flags.has("items") && !plans_by_rollouts)
    throw UsageError("grevit eval: --items sets the futures of the rollout planner (--policy grevit --futures F) "
                     "and of grevit-plan; the other policies do not use it");

  std::vector<SetToEval> sets;
  if (flags.has("sequences")) {
    const std::string path = flags.get("sequences");
    sets.push_back({std::filesystem::path(path).filename().string(), path, {}});
  } else {
    std::vector<std::string> names = flags.get_list("data");
    if (names.size() == 1 && names[0] == "all") names = {"random", "cut1", "cut2"};
    const std::string dir = find_data_dir();
    for (const auto& n : names) {
      bpp::Dataset d;
      try {
        d = bpp::parse_dataset(n);
      } catch (const bpp::InputError& e) {
        throw UsageError(std::string("grevit eval: --data: ") + e.what() + " (or all)");
      }
      const std::string file = bpp::dataset_name(d) + "_" + bpp::to_string(bin) + ".csv";
      const std::string path = (std::filesystem::path(dir) / file).string();
      if (!std::filesystem::exists(path)) {
        throw bpp::InputError(path + ": no shipped " + bpp::dataset_name(d) + " set for bin " + bpp::to_string(bin) +
                              " (shipped: bins 10x10x10, 9x9x9, 8x8x8, 7x7x7; or make one with grevit gen)");
      }
      sets.push_back({bpp::dataset_display_name(d), path, {}});
    }
  }
  for (auto& s : sets) {
    s.sequences = read_sequences_of(grid, s.path);
    if (count > 0 && static_cast<size_t>(count) < s.sequences.size()) s.sequences.resize(static_cast<size_t>(count));
  }
  // The planner assumes its futures come from this distribution: say so when the sequences do not.
  if (plans_by_rollouts) {
    if (const auto items = planner_items(flags)) {
      for (const auto& s : sets) {
        size_t outside = 0, total = 0;
        for (const auto& seq : s.sequences)
          for (const auto& b : seq) {
            ++total;
            if (!items->contains(b, bin)) ++outside;
          }
        if (outside > 0)
          std::cerr << "grevit eval: warning: " << outside << " of " << total << " blocks of " << s.path
                    << " are outside the item distribution '" << items->label() << "' ("
                    << (flags.has("items") ? flags.get("items") : "the model's own")
                    << ") that the planner draws its futures from\n";
      }
    }
  }
  const bool want_placements = flags.has("placements");
  if (want_placements && (policy_list.size() != 1 || sets.size() != 1)) {
    throw UsageError("grevit eval: --placements needs exactly one policy and one sequence set");
  }
  if (want_placements) refuse_overwriting_an_input(flags.get("placements"), sets.front().path);

  std::ostringstream table;
  table << "| policy |";
  for (const auto& s : sets) table << ' ' << s.label << " |";
  table << " sequences | time (s) |\n|---|";
  for (size_t i = 0; i < sets.size(); ++i) table << "---|";
  table << "---|---|\n";
  if (grid.millimetres())
    std::cout << "bin " << flags.get("bin") << " mm at " << grid.resolution_mm << " mm per cell (blocks rounded up to whole cells): ";
  std::cout << "bin " << bpp::to_string(bin) << ", " << orient << " orientations, "
            << (bin.stability == bpp::Stability::Zhao ? "" : bpp::stability_name(bin.stability) + " stability, ") << threads
            << " thread(s); packing ratio mean ± std over sequences\n";
  for (const auto& p : policy_list) {
    table << "| " << p << " |";
    double seconds = 0;
    std::string ns;
    for (const auto& s : sets) {
      const CellResult r = evaluate(p, flags, bin, s.sequences, orient, threads, want_placements);
      table << ' ' << fmt(r.mean, 3) << " ± " << fmt(r.stddev, 3) << " |";
      seconds += r.seconds;
      if (!ns.empty()) ns += '/';
      ns += std::to_string(r.n);
      if (want_placements && parallel::world().rank == 0)
        write_placements(flags.get("placements"), r, grid.resolution_mm);
    }
    table << ' ' << ns << " | " << fmt(seconds, 3) << " |\n";
  }
  std::cout << table.str();
  if (want_placements) std::cout << "placements written to " << flags.get("placements") << "\n";
  return 0;
}

// mpirun -np N grevit eval: every rank evaluates its share, rank 0 prints and writes (mpi_eval.h).
int cmd_eval(const std::vector<std::string>& args) {
  return run_on_every_rank([&] { return eval_on_this_rank(args); });
}

}  // namespace grevit::cli
