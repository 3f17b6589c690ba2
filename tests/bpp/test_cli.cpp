// End-to-end: the grevit program and the independent Python checker (tools/check_placements.py).
#include <gtest/gtest.h>
#include <sched.h>
#include <unistd.h>
#include <sys/resource.h>
#include <sys/wait.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <regex>
#include <tuple>
#include <sstream>
#include <vector>

#include "bpp/items.h"
#include "bpp/sequences.h"

namespace fs = std::filesystem;

namespace {

const std::string kGrevit = std::string(GREVIT_BINARY_DIR) + "/examples/grevit";
const std::string kSource = GREVIT_SOURCE_DIR;
const std::string kChecker = "python3 " + kSource + "/tools/check_placements.py";

struct CmdResult {
  int code;
  std::string out;
};

// Scratch files live in a folder of this test process: ctest runs tests in parallel processes.
fs::path scratch_dir() {
  const fs::path d = fs::path(GREVIT_BINARY_DIR) / ("test_bpp_cli_" + std::to_string(getpid()));
  fs::create_directories(d);
  return d;
}

CmdResult run(const std::string& cmd) {
  const std::string out_file = (scratch_dir() / "command_output.txt").string();
  const int status = std::system((cmd + " > " + out_file + " 2>&1").c_str());
  std::ifstream in(out_file);
  std::stringstream ss;
  ss << in.rdbuf();
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, ss.str()};
}

std::string tmp(const std::string& name) { return (scratch_dir() / name).string(); }

#define REQUIRE_GREVIT()                                                       \
  if (!fs::exists(kGrevit)) GTEST_SKIP() << kGrevit << " not built";           \
  if (std::system("python3 -c 'import fractions' > /dev/null 2>&1") != 0) GTEST_SKIP() << "no python3"

}  // namespace

TEST(Cli, EveryHeuristicPassesTheIndependentChecker) {
  REQUIRE_GREVIT();
  // First 50 sequences of each shipped bin-10 set, plus a generated bin-8 set in two-orientation mode.
  for (const std::string data : {"random", "cut1", "cut2"}) {
    const std::string seqs = kSource + "/data/" + data + "_10x10x10.csv";
    for (const std::string policy : {"cp", "ep", "ems", "hm", "dbl", "hm-full", "dbl-full"}) {
      const std::string pl = tmp("pl_" + data + "_" + policy + ".csv");
      CmdResult r = run(kGrevit + " eval --policy " + policy + " --sequences " + seqs +
                  " --bin 10,10,10 --count 50 --placements " + pl);
      ASSERT_EQ(r.code, 0) << r.out;
      EXPECT_NE(r.out.find("| " + policy + " |"), std::string::npos) << r.out;
      // The checker reads the whole sequence file; it only has placements for the first 50, and
      // its mean is over those 50, the figure the eval printed (3 decimals).
      const std::string row = "| " + policy + " | ";
      const double eval_mean = std::stod(r.out.substr(r.out.find(row) + row.size()));
      r = run(kChecker + " --bin 10,10,10 --sequences " + seqs + " --placements " + pl);
      EXPECT_EQ(r.code, 0) << policy << " on " << data << ": " << r.out;
      EXPECT_NE(r.out.find("0 violation(s)"), std::string::npos) << r.out;
      EXPECT_NE(r.out.find("50 of 500 sequences placed"), std::string::npos) << r.out;
      const std::string key = "mean packing ratio ";
      ASSERT_NE(r.out.find(key), std::string::npos) << r.out;
      EXPECT_NEAR(std::stod(r.out.substr(r.out.find(key) + key.size())), eval_mean, 0.0006) << r.out;
    }
  }
  const std::string seqs = tmp("cut2_8.csv");
  ASSERT_EQ(run(kGrevit + " gen --data cut2 --bin 8,8,8 --count 30 --seed 5 --out " + seqs).code, 0);
  for (const std::string policy : {"hm", "ems"}) {
    const std::string pl = tmp("pl2_" + policy + ".csv");
    CmdResult r = run(kGrevit + " eval --policy " + policy + " --sequences " + seqs +
                " --bin 8,8,8 --orientations 2 --threads 2 --placements " + pl);
    ASSERT_EQ(r.code, 0) << r.out;
    r = run(kChecker + " --bin 8,8,8 --orientations 2 --sequences " + seqs + " --placements " + pl);
    EXPECT_EQ(r.code, 0) << r.out;
  }
}

TEST(Cli, CheckerCatchesCorruptedPlacements) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("rand_small.csv");
  ASSERT_EQ(run(kGrevit + " gen --data random --bin 10,10,10 --count 5 --seed 3 --out " + seqs).code, 0);
  const std::string pl = tmp("pl_ok.csv");
  ASSERT_EQ(run(kGrevit + " eval --policy hm --sequences " + seqs + " --bin 10,10,10 --placements " + pl).code, 0);
  ASSERT_EQ(run(kChecker + " --bin 10,10,10 --sequences " + seqs + " --placements " + pl).code, 0);
  std::ifstream in(pl);
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  ASSERT_GT(lines.size(), 5u);
  auto write_variant = [&](size_t row, int field, const std::string& value) {
    std::vector<std::string> copy = lines;
    std::vector<std::string> f;
    std::stringstream ss(copy[row]);
    for (std::string x; std::getline(ss, x, ',');) f.push_back(x);
    f[static_cast<size_t>(field)] = value;
    std::string joined;
    for (size_t i = 0; i < f.size(); ++i) joined += (i ? "," : "") + f[i];
    copy[row] = joined;
    const std::string path = tmp("pl_bad.csv");
    std::ofstream out(path);
    for (const auto& l : copy) out << l << "\n";
    return path;
  };
  // Row 3 = the third placement of sequence 0: a wrong z (one above where it rests).
  {
    std::stringstream ss(lines[3]);
    std::vector<std::string> f;
    for (std::string x; std::getline(ss, x, ',');) f.push_back(x);
    const CmdResult r = run(kChecker + " --bin 10,10,10 --sequences " + seqs + " --placements " +
                      write_variant(3, 4, std::to_string(std::stoi(f[4]) + 1)));
    EXPECT_EQ(r.code, 1) << r.out;
    EXPECT_NE(r.out.find("highest cell under the footprint"), std::string::npos) << r.out;
  }
  {  // extents not a permutation of the block
    const CmdResult r = run(kChecker + " --bin 10,10,10 --sequences " + seqs + " --placements " + write_variant(1, 5, "9"));
    EXPECT_NE(r.code, 0) << r.out;
  }
  {  // outside the bin
    const CmdResult r = run(kChecker + " --bin 10,10,10 --sequences " + seqs + " --placements " + write_variant(1, 2, "9"));
    EXPECT_NE(r.code, 0) << r.out;
  }
}

TEST(Cli, UsageAndInputErrors) {
  REQUIRE_GREVIT();
  CmdResult r = run(kGrevit + " eval --policy hm --data random --bin 10,10");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("'10,10'"), std::string::npos) << r.out;
  r = run(kGrevit + " gen --data random --bin 10,10,10 --count -3 --seed 1 --out /dev/null");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--count '-3'"), std::string::npos) << r.out;
  r = run(kGrevit + " gen --data random --bin 10,10,10 --count 3 --out /dev/null");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("missing required flag --seed"), std::string::npos) << r.out;
  r = run(kGrevit + " eval --policy hm --data random --bin 10,10,10 --colour red");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("unknown flag --colour"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("--policy"), std::string::npos) << r.out;
  r = run(kGrevit + " eval --policy best --data random --bin 10,10,10");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("cp, ep, ems, hm, dbl"), std::string::npos) << r.out;
  r = run(kGrevit + " frobnicate");
  EXPECT_EQ(r.code, 2);
  r = run(kGrevit + " eval --help");
  EXPECT_EQ(r.code, 0);
  EXPECT_NE(r.out.find("--placements"), std::string::npos);
  r = run(kGrevit + " --help");
  EXPECT_EQ(r.code, 0);
  EXPECT_NE(r.out.find("eval"), std::string::npos);
  // Bad file: exit 1 with file and line.
  const std::string bad = tmp("bad.csv");
  {
    std::ofstream(bad) << "sequence,x,y,z\n0,2,2,2\n0,2,two,2\n";
  }
  r = run(kGrevit + " eval --policy hm --sequences " + bad + " --bin 10,10,10");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find(bad + ":3"), std::string::npos) << r.out;
  r = run(kGrevit + " eval --policy hm --sequences /nonexistent.csv --bin 10,10,10");
  EXPECT_EQ(r.code, 1);
  r = run("GREVIT_DATA_DIR=" + kSource + "/data " + kGrevit + " eval --policy hm --data random --bin 6,6,6");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find("no shipped random set for bin 6x6x6"), std::string::npos) << r.out;
}

// The flag parser (CLI11 under grevit::cli::Flags): "--name value" and "--name=value" read the
// same, and every misuse is refused with exit 2 and a message naming the flag.
TEST(Cli, FlagsReadBothSpellingsAndRefuseMisuseNamingTheFlag) {
  REQUIRE_GREVIT();
  const std::string spaced = tmp("flags_spaced.csv"), inline_values = tmp("flags_inline.csv");
  CmdResult r = run(kGrevit + " gen --data random --bin 8,8,8 --count 3 --seed 5 --out " + spaced);
  ASSERT_EQ(r.code, 0) << r.out;
  r = run(kGrevit + " gen --data=random --bin=8,8,8 --count=3 --seed=5 --out=" + inline_values);
  ASSERT_EQ(r.code, 0) << r.out;
  const auto text = [](const std::string& path) {
    std::ifstream in(path);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  EXPECT_FALSE(text(spaced).empty());
  EXPECT_EQ(text(spaced), text(inline_values));
  // A value may start with "-"; an empty inline value is the flag's value, not the next argument.
  const std::string gen = kGrevit + " gen --data random --bin 8,8,8 --out /dev/null ";
  const std::vector<std::pair<std::string, std::string>> refused{
      {gen + "--count 3 --seed 1 --seed 2", "flag --seed given twice"},
      {gen + "--count 3 --seed", "flag --seed needs a value (S)"},
      {gen + "--count= --seed 1", "--count '': expected an integer"},
      {gen + "--count -3 --seed 1", "--count '-3'"},
      {gen + "--count 3 --seed 1 stray", "unexpected argument 'stray' (flags look like --name value)"},
      {gen + "--count 3 --seed 1 -x", "unexpected argument '-x'"},
      {gen + "--count 3 --seed 1 --colour=red", "unknown flag --colour; valid flags: --data, --items, --bin"},
      {gen + "--count 3", "missing required flag --seed S (see grevit gen --help)"},
      {kGrevit + " eval --policy hm --data random --bin 10,10,10 --any-stability=yes",
       "flag --any-stability takes no value"},
  };
  for (const auto& [cmd, message] : refused) {
    r = run(cmd);
    EXPECT_EQ(r.code, 2) << cmd << "\n" << r.out;
    EXPECT_NE(r.out.find("error: grevit "), std::string::npos) << cmd << "\n" << r.out;
    EXPECT_NE(r.out.find(message), std::string::npos) << cmd << "\n" << r.out;
  }
  // --help, even after an unknown flag, prints each flag with its value name, its default or
  // "(required)" and its help text.
  for (const std::string cmd : {" gen --help", " gen --count 3 --colour red -h"}) {
    r = run(kGrevit + cmd);
    EXPECT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(r.out.rfind("usage: grevit gen --bin X,Y,Z --count N --seed S --out FILE [options]", 0), 0u) << r.out;
    EXPECT_NE(r.out.find("--orientations 1|2|6"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("every block must fit the bin in these orientations (default 6)"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("seed (non-negative integer) (required)"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("--help"), std::string::npos) << r.out;
  }
}

// grevit --version prints the version that project(grevit VERSION ...) in CMakeLists.txt sets.
TEST(Cli, VersionIsTheProjectVersion) {
  REQUIRE_GREVIT();
  std::ifstream in(kSource + "/CMakeLists.txt");
  const std::string cmake_lists(std::istreambuf_iterator<char>(in), {});
  std::smatch m;
  ASSERT_TRUE(std::regex_search(cmake_lists, m, std::regex(R"(project\(grevit VERSION ([0-9]+\.[0-9]+\.[0-9]+))")));
  for (const std::string cmd : {" --version", " version"}) {
    const CmdResult r = run(kGrevit + cmd);
    EXPECT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(r.out, "grevit " + m[1].str() + "\n");
  }
  EXPECT_NE(run(kGrevit + " --help").out.find("--version"), std::string::npos);
}

TEST(Cli, LookaheadPlannerRunsAndRefusesBadSettings) {
  REQUIRE_GREVIT();
  const std::string base = "GREVIT_DATA_DIR=" + kSource + "/data " + kGrevit + " eval --policy grevit --model " +
                           kSource + "/models/grevit-bin10.safetensors --data cut2 --bin 10,10,10 --count 3";
  CmdResult r = run(base + " --lookahead 3 --expansions 4");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("| grevit |"), std::string::npos) << r.out;
  r = run(base + " --lookahead 0");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--lookahead '0'"), std::string::npos) << r.out;
  r = run(base + " --lookahead 3 --q-weight 2");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--q-weight '2'"), std::string::npos) << r.out;
  r = run(base + " --lookahead 3 --exploration lots");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--exploration 'lots'"), std::string::npos) << r.out;
}

// eval's workers take the sequences as they come free, bound one per CPU or not: the placements
// are those of one thread whatever the count and the binding.
TEST(Cli, EvalWorkersPlayTheSameSequencesAnyWayTheyAreSharedOrBound) {
  REQUIRE_GREVIT();
  const std::string base =
      "GREVIT_DATA_DIR=" + kSource + "/data " + kGrevit + " eval --policy hm-full --data cut2 --bin 10,10,10 --count 9";
  const std::string dir = ::testing::TempDir();
  auto placements = [&](const std::string& flags, const std::string& name) {
    const CmdResult r = run(base + " " + flags + " --placements " + dir + name);
    EXPECT_EQ(r.code, 0) << r.out;
    std::ifstream in(dir + name);
    return std::string((std::istreambuf_iterator<char>(in)), {});
  };
  const std::string one = placements("--threads 1", "ew1.csv");
  EXPECT_GT(one.size(), 100u);
  EXPECT_EQ(placements("--threads 2 --bind-threads on", "ew2.csv"), one);
  EXPECT_EQ(placements("--threads 3 --bind-threads off", "ew3.csv"), one);
  CmdResult r = run(base + " --threads 2 --bind-threads always");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("--bind-threads 'always': expected auto, on or off"), std::string::npos) << r.out;
  r = run("GREVIT_BIND_THREADS=always " + base);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("GREVIT_BIND_THREADS 'always': expected auto, on or off"), std::string::npos) << r.out;
}

TEST(Cli, RolloutPlannerRunsTheSameOnAnyThreadCountAndRefusesBadSettings) {
  REQUIRE_GREVIT();
  const std::string base = "GREVIT_DATA_DIR=" + kSource + "/data " + kGrevit + " eval --policy grevit --model " +
                           kSource + "/models/grevit-bin10.safetensors --data cut1 --bin 10,10,10 --count 4";
  const std::string dir = ::testing::TempDir();
  CmdResult r = run(base + " --lookahead 3 --futures 4 --top-actions 3 --threads 1 --placements " + dir + "rp1.csv");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("| grevit |"), std::string::npos) << r.out;
  r = run(base + " --lookahead 3 --futures 4 --top-actions 3 --threads 2 --placements " + dir + "rp2.csv");
  ASSERT_EQ(r.code, 0) << r.out;
  std::ifstream a(dir + "rp1.csv"), b(dir + "rp2.csv");
  const std::string pa((std::istreambuf_iterator<char>(a)), {}), pb((std::istreambuf_iterator<char>(b)), {});
  EXPECT_GT(pa.size(), 100u);
  EXPECT_EQ(pa, pb);
  r = run(kChecker + " --bin 10,10,10 --sequences " + kSource + "/data/cut1_10x10x10.csv --placements " + dir +
          "rp1.csv");
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("0 violation(s)"), std::string::npos) << r.out;
  // Two-orientation mode on a smaller bin than the critic's: rollouts use the same two orientations.
  r = run("GREVIT_DATA_DIR=" + kSource + "/data " + kGrevit + " eval --policy grevit --model " + kSource +
          "/models/grevit-bin10.safetensors --data cut2 --bin 8,8,8 --count 3 --orientations 2 --futures 4 "
          "--placements " + dir + "rp8.csv");
  ASSERT_EQ(r.code, 0) << r.out;
  r = run(kChecker + " --bin 8,8,8 --orientations 2 --sequences " + kSource + "/data/cut2_8x8x8.csv --placements " +
          dir + "rp8.csv");
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("0 violation(s)"), std::string::npos) << r.out;
  r = run(base + " --futures 4 --expansions 8");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--expansions sets the MCTS planner"), std::string::npos) << r.out;
  r = run(base + " --rollout-policy hm");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--rollout-policy needs --futures"), std::string::npos) << r.out;
  r = run(base + " --futures 4 --rollout-policy ems");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("rollout policy 'ems'"), std::string::npos) << r.out;
  // --tree-symmetries belongs to MCTS: refused beside the rollout planner, the greedy critic, or
  // out of its range.
  r = run(base + " --futures 4 --tree-symmetries 2");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--tree-symmetries sets the MCTS planner"), std::string::npos) << r.out;
  r = run(base + " --tree-symmetries 2");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--tree-symmetries is a setting of MCTS"), std::string::npos) << r.out;
  r = run(base + " --lookahead 3 --tree-symmetries 9");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--tree-symmetries '9': expected an integer in 1..8"), std::string::npos) << r.out;
}

TEST(Cli, LookaheadPlaysTheLazySearchUnlessTheEagerOneIsAskedFor) {
  REQUIRE_GREVIT();
  const std::string base = "GREVIT_DATA_DIR=" + kSource + "/data " + kGrevit + " eval --policy grevit --model " +
                           kSource + "/models/grevit-bin10.safetensors --data random --bin 10,10,10 --count 2 "
                           "--lookahead 5 --placements " + ::testing::TempDir();
  auto placements = [&](const std::string& name, const std::string& flags) {
    const CmdResult r = run(base + name + " " + flags);
    EXPECT_EQ(r.code, 0) << r.out;
    std::ifstream in(::testing::TempDir() + name);
    return std::string((std::istreambuf_iterator<char>(in)), {});
  };
  const std::string by_default = placements("mcts_default.csv", "");
  EXPECT_GT(by_default.size(), 100u);
  EXPECT_EQ(by_default, placements("mcts_lazy.csv", "--search lazy --lazy-nodes 160 --leaves-per-call 8 --exploration 0.04"));
  const std::string eager = placements("mcts_eager.csv", "--search eager");
  EXPECT_EQ(eager, placements("mcts_expansions.csv", "--expansions 32 --leaves-per-call 1 --exploration 0.02"))
      << "an eager budget alone asks for the eager search, at its own defaults";
  EXPECT_NE(by_default, eager) << "the two searches played the same: the check would not discriminate";
  const std::string mcts = "GREVIT_DATA_DIR=" + kSource + "/data " + kGrevit + " eval --policy grevit --model " +
                           kSource + "/models/grevit-bin10.safetensors --data random --bin 10,10,10 --count 1 --lookahead 3 ";
  for (const auto& [flags, expected] :
       {std::pair<std::string, std::string>{"--search wide", "--search 'wide': expected lazy or eager"},
        {"--search eager --lazy-nodes 10", "--lazy-nodes sets the lazy search, not --search eager"},
        {"--search lazy --expansions 10", "--expansions is the eager search's budget"},
        {"--lazy-nodes 0", "--lazy-nodes '0': expected an integer in 1..1000000"}}) {
    const CmdResult r = run(mcts + flags);
    EXPECT_EQ(r.code, 2) << flags << "\n" << r.out;
    EXPECT_NE(r.out.find(expected), std::string::npos) << flags << "\n" << r.out;
  }
}

TEST(Cli, HeuristicTableOnShippedSets) {
  REQUIRE_GREVIT();
  const CmdResult r = run("GREVIT_DATA_DIR=" + kSource + "/data " + kGrevit +
                    " eval --policy all --data all --bin 10,10,10 --count 100");
  ASSERT_EQ(r.code, 0) << r.out;
  for (const char* s : {"| Random | CUT-1 | CUT-2 |", "| cp |", "| ep |", "| ems |", "| hm |", "| dbl |", "100/100/100"}) {
    EXPECT_NE(r.out.find(s), std::string::npos) << s << "\n" << r.out;
  }
}

namespace {

std::string file_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void write_text(const std::string& path, const std::string& text) { std::ofstream(path) << text; }

}  // namespace

TEST(Cli, GenFromAnItemsFileAndItsRefusals) {
  REQUIRE_GREVIT();
  const std::string robot = kSource + "/data/items/robot-8.json";
  CmdResult r = run(kGrevit + " gen --items " + robot + " --bin 8,8,8 --count 200 --seed 2008 --out " + tmp("robot.csv"));
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("200 robot-8 sequences, 1600 blocks"), std::string::npos) << r.out;
  EXPECT_EQ(file_text(tmp("robot.csv")), file_text(kSource + "/data/robot_8x8x8.csv"));  // the shipped set's command
  // The built-in datasets as items files give the shipped sets (make_all.sh's seeds).
  r = run(kGrevit + " gen --items " + kSource + "/data/items/cut2.json --bin 10,10,10 --count 500 --seed 1103 --out " +
          tmp("cut2.csv"));
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(file_text(tmp("cut2.csv")), file_text(kSource + "/data/cut2_10x10x10.csv"));

  write_text(tmp("big.json"), R"({"kind": "catalogue", "boxes": [{"size": [2, 2, 2]}, {"size": [9, 2, 2]}]})");
  write_text(tmp("bad.json"), R"({"kind": "uniform", "sides": [2, 3], "lenght": 4})");
  const std::vector<std::tuple<std::string, int, std::string>> cases{
      {"gen --items " + robot + " --data random --bin 8,8,8 --count 1 --seed 1 --out " + tmp("x.csv"), 2,
       "exactly one of --data NAME or --items FILE"},
      {"gen --items " + tmp("big.json") + " --bin 8,8,8 --count 1 --seed 1 --out " + tmp("x.csv"), 1,
       "'boxes[1].size' 9x2x2 does not fit bin 8x8x8"},
      {"gen --items " + tmp("bad.json") + " --bin 8,8,8 --count 1 --seed 1 --out " + tmp("x.csv"), 1,
       "'lenght': unknown field"},
      {"gen --items " + tmp("missing.json") + " --bin 8,8,8 --count 1 --seed 1 --out " + tmp("x.csv"), 1,
       "cannot open the items file"},
      {"gen --items " + robot + " --bin 12,12,12 --count 1 --seed 1 --out " + tmp("x.csv"), 1, "no grid of exactly 8"},
      {"gen --items " + robot + " --bin 8,8,8 --orientations 4 --count 1 --seed 1 --out " + tmp("x.csv"), 2,
       "--orientations '4'"},
      {"eval --policy hm --data random --bin 10,10,10 --orientations 3", 2, "--orientations '3'"},
      {"eval --policy hm --data random --bin 10,10,10 --items " + robot, 2, "--items sets the futures"},
      {"train --bin 8,8,8 --data random --items " + robot + " --steps 10 --out " + tmp("t"), 2, "not both"},
      {"train --bin 12,12,12 --items " + robot + " --steps 10 --out " + tmp("t"), 1, "no grid of exactly 8"},
  };
  for (const auto& [args, code, message] : cases) {
    r = run(kGrevit + " " + args);
    EXPECT_EQ(r.code, code) << args << "\n" << r.out;
    EXPECT_NE(r.out.find(message), std::string::npos) << args << "\n" << r.out;
  }
}

TEST(Cli, OneTwoAndSixOrientationsPassTheChecker) {
  REQUIRE_GREVIT();
  const std::string seqs = kSource + "/data/random_10x10x10.csv";
  std::string ratios;
  for (const std::string n : {"1", "2", "6"}) {
    const std::string pl = tmp("pl_o" + n + ".csv");
    CmdResult r = run(kGrevit + " eval --policy hm --sequences " + seqs + " --bin 10,10,10 --count 30 --orientations " +
                      n + " --placements " + pl);
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_NE(r.out.find(n + " orientations"), std::string::npos) << r.out;
    r = run(kChecker + " --sequences " + seqs + " --placements " + pl + " --bin 10,10,10 --orientations " + n);
    EXPECT_EQ(r.code, 0) << n << " orientations: " << r.out;
    ratios += r.out;
  }
  // One orientation: every placement keeps the block as it arrived (dx, dy, dz) = (x, y, z).
  std::ifstream seq_in(seqs), pl_in(tmp("pl_o1.csv"));
  std::string sl, pl;
  std::getline(seq_in, sl);
  std::getline(pl_in, pl);
  std::map<std::pair<int, int>, std::string> arrived;  // (sequence, step) -> "x,y,z"
  for (int last = -1, step = 0; std::getline(seq_in, sl);) {
    int s, x, y, z;
    char c;
    std::istringstream(sl) >> s >> c >> x >> c >> y >> c >> z;
    if (s >= 30) break;
    step = s == last ? step + 1 : 0;
    last = s;
    arrived[{s, step}] = std::to_string(x) + "," + std::to_string(y) + "," + std::to_string(z);
  }
  int checked = 0;
  while (std::getline(pl_in, pl)) {
    std::vector<std::string> f;
    std::istringstream ss(pl);
    for (std::string v; std::getline(ss, v, ',');) f.push_back(v);
    ASSERT_EQ(f.size(), 8u);
    const std::pair<int, int> key{std::stoi(f[0]), std::stoi(f[1])};
    EXPECT_EQ(f[5] + "," + f[6] + "," + f[7], arrived[key]) << pl;
    ++checked;
  }
  EXPECT_GT(checked, 100);
}

TEST(Cli, AModelTrainedOnAnItemsFileKeepsItForThePlannersFutures) {
  REQUIRE_GREVIT();
  const std::string robot = kSource + "/data/items/robot-8.json";
  const std::string out = tmp("robot-model");
  fs::remove_all(out);
  CmdResult r = run(kGrevit + " train --bin 8,8,8 --items " + robot + " --orientations 2 --steps 200 --out " + out +
                    " --targets rollout --rollout-futures 2 --warmup 64 --warmup-policy hm-full --features 8 --heads 2"
                    " --layers 1 --mlp 16 --validate-every 200 --validation-sequences 4 --threads 1");
  ASSERT_EQ(r.code, 0) << r.out;
  const std::string model = out + "/model.safetensors";
  EXPECT_NE(file_text(model).find(R"(robot-8)"), std::string::npos);
  // The rollout planner draws its futures from the model's distribution with no --items: sequences
  // of other blocks (sides of 2 in the shipped Random set) are flagged, the robot set is not.
  const std::string eval = kGrevit + " eval --policy grevit --model " + model + " --bin 8,8,8 --orientations 2 --futures 2 --count 3 ";
  r = run(eval + "--sequences " + kSource + "/data/random_8x8x8.csv");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("outside the item distribution 'robot-8' (the model's own)"), std::string::npos) << r.out;
  r = run(eval + "--sequences " + kSource + "/data/robot_8x8x8.csv");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(r.out.find("outside the item distribution"), std::string::npos) << r.out;
  // --items overrides the model's.
  r = run(eval + "--sequences " + kSource + "/data/robot_8x8x8.csv --items " + kSource + "/data/items/random.json");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("outside the item distribution 'random'"), std::string::npos) << r.out;

  // A distribution with a block side longer than floor(max side / 2) gets a patch that holds it.
  write_text(tmp("wide.json"), R"({"kind": "catalogue", "boxes": [{"size": [7, 6, 3]}, {"size": [2, 2, 2]}]})");
  const std::string wide = tmp("wide-model");
  fs::remove_all(wide);
  r = run(kGrevit + " train --bin 10,10,10 --items " + tmp("wide.json") + " --steps 40 --out " + wide +
          " --warmup 32 --features 8 --heads 2 --layers 1 --mlp 16 --validate-every 40 --validation-sequences 2 --threads 1");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(file_text(wide + "/model.safetensors").find(R"("critic.patch_side":"7")"), std::string::npos);
}

// ---- Hostile inputs (issue 14): exit 1 or 2, a message naming the file, field or flag, within
// seconds.

namespace {

// A safetensors file by hand (this test program does not link nn/): the 8-byte little-endian
// header length, the JSON header, the data.
void write_safetensors(const std::string& path, const std::string& header, const std::string& data = "") {
  std::string out(8, '\0');
  for (int i = 0; i < 8; ++i) out[static_cast<size_t>(i)] = static_cast<char>((header.size() >> (8 * i)) & 0xFF);
  std::ofstream(path, std::ios::binary) << out << header << data;
}

// The metadata of a grevit model with one field replaced, and no tensors.
std::string model_header(const std::string& field, const std::string& value) {
  std::map<std::string, std::string> m{{"format", "grevit-critic-1"}, {"critic.features", "64"},
                                       {"critic.heads", "4"}, {"critic.layers", "3"}, {"critic.radius", "3"},
                                       {"critic.mlp_hidden", "128"}, {"critic.patch_side", "5"},
                                       {"critic.max_side", "10"}, {"critic.sigmoid_output", "1"},
                                       {"critic.height_scale", "10"}};
  m[field] = value;
  std::string h = "{\"__metadata__\":{";
  for (auto it = m.begin(); it != m.end(); ++it) h += (it == m.begin() ? "\"" : ",\"") + it->first + "\":\"" + it->second + "\"";
  return h + "}}";
}

struct Timed {
  CmdResult result;
  double seconds;
};
Timed run_timed(const std::string& cmd) {
  const auto t0 = std::chrono::steady_clock::now();
  CmdResult r = run(cmd);
  return {r, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count()};
}

}  // namespace

TEST(Cli, HostileModelFilesAreRefusedQuicklyNamingTheField) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("hostile_seqs.csv");
  ASSERT_EQ(run(kGrevit + " gen --data random --bin 10,10,10 --count 2 --seed 3 --out " + seqs).code, 0);
  const std::string eval = kGrevit + " eval --policy grevit --sequences " + seqs + " --bin 10,10,10 --model ";
  const std::string model = tmp("hostile.safetensors");
  // Metadata asking for a huge network (it was built before its tensors were checked: 105 s and
  // 10 GB for critic.layers = 100000), out-of-range or malformed fields.
  for (const auto& [field, value] : std::vector<std::pair<std::string, std::string>>{
           {"critic.layers", "100000"}, {"critic.mlp_hidden", "1000000"}, {"critic.features", "4097"},
           {"critic.radius", "2124266926"}, {"critic.max_side", "101"}, {"critic.layers", "99999999999999999999"},
           {"critic.heads", "3"}, {"critic.features", "1e3"}}) {
    write_safetensors(model, model_header(field, value));
    const Timed t = run_timed(eval + model);
    EXPECT_EQ(t.result.code, 1) << field << " = " << value << ": " << t.result.out;
    EXPECT_NE(t.result.out.find("'" + field + "'"), std::string::npos) << t.result.out;
    EXPECT_NE(t.result.out.find(model), std::string::npos) << t.result.out;
    EXPECT_LT(t.seconds, 10) << field << " = " << value;
  }
  // In bounds but large (64 layers of width 4096, MLP 16384: 51 GB) and no tensors to hold it.
  std::string h = model_header("critic.features", "4096");
  h.replace(h.find("\"critic.layers\":\"3\""), 19, "\"critic.layers\":\"64\"");
  h.replace(h.find("\"critic.mlp_hidden\":\"128\""), 25, "\"critic.mlp_hidden\":\"16384\"");
  write_safetensors(model, h);
  Timed t = run_timed(eval + model);
  EXPECT_EQ(t.result.code, 1) << t.result.out;
  EXPECT_NE(t.result.out.find("describes a network of"), std::string::npos) << t.result.out;
  EXPECT_LT(t.seconds, 10);
  // An 80-byte file with a tensor of 2^62 floats over 0 bytes.
  write_safetensors(model, R"({"x":{"dtype":"F32","shape":[4611686018427387904],"data_offsets":[0,0]}})");
  t = run_timed(eval + model);
  EXPECT_EQ(t.result.code, 1) << t.result.out;
  EXPECT_NE(t.result.out.find("'x'"), std::string::npos) << t.result.out;
  // A directory.
  t = run_timed(eval + scratch_dir().string());
  EXPECT_EQ(t.result.code, 1) << t.result.out;
  EXPECT_NE(t.result.out.find("is a directory"), std::string::npos) << t.result.out;
  // Through a pipe: the real model reads as from its file; 10 bytes are refused at once.
  const std::string shipped = kSource + "/models/grevit-bin10.safetensors";
  if (fs::exists(shipped)) {
    const CmdResult direct = run(eval + shipped);
    ASSERT_EQ(direct.code, 0) << direct.out;
    t = run_timed("cat " + shipped + " | " + eval + "/dev/stdin");
    EXPECT_EQ(t.result.code, 0) << t.result.out;
    auto table_row = [](const std::string& out) { return out.substr(out.find("| grevit |")); };
    EXPECT_EQ(table_row(t.result.out).substr(0, 30), table_row(direct.out).substr(0, 30)) << t.result.out;
  }
  t = run_timed("printf '\\377\\377\\377\\377\\377\\377\\377\\0ab' | " + eval + "/dev/stdin");
  EXPECT_EQ(t.result.code, 1) << t.result.out;
  EXPECT_NE(t.result.out.find("/dev/stdin"), std::string::npos) << t.result.out;
  EXPECT_LT(t.seconds, 10);
}

TEST(Cli, BadCommandLinesNameTheFlagOrFile) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("cmdline_seqs.csv");
  ASSERT_EQ(run(kGrevit + " gen --data random --bin 10,10,10 --count 2 --seed 3 --out " + seqs).code, 0);
  std::ifstream in(seqs);
  const std::string before((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  // A directory as the sequence file.
  CmdResult r = run(kGrevit + " eval --policy hm --bin 10,10,10 --sequences " + scratch_dir().string());
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find("is a directory"), std::string::npos) << r.out;
  // --placements naming the sequence file itself (also through another path to it).
  for (const std::string& same : {seqs, scratch_dir().string() + "/./cmdline_seqs.csv"}) {
    r = run(kGrevit + " eval --policy hm --bin 10,10,10 --sequences " + seqs + " --placements " + same);
    EXPECT_EQ(r.code, 2) << r.out;
    EXPECT_NE(r.out.find("--placements"), std::string::npos) << r.out;
  }
  std::ifstream again(seqs);
  EXPECT_EQ(std::string((std::istreambuf_iterator<char>(again)), std::istreambuf_iterator<char>()), before);
  // train --out naming a file, or a folder that cannot be made.
  r = run(kGrevit + " train --steps 10 --out " + seqs);
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find(seqs + ": exists and is not a folder"), std::string::npos) << r.out;
  r = run(kGrevit + " train --steps 10 --out " + seqs + "/sub");
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find("cannot create the output folder"), std::string::npos) << r.out;
  // --bind-threads: a bad value is named; `on` says which CPUs it took (one each).
  r = run(kGrevit + " train --steps 10 --out " + tmp("bind_run") + " --bind-threads sometimes");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("--bind-threads 'sometimes': expected auto, on or off"), std::string::npos) << r.out;
  cpu_set_t cpus;
  CPU_ZERO(&cpus);
  if (sched_getaffinity(0, sizeof cpus, &cpus) == 0 && CPU_COUNT(&cpus) >= 2) {
    r = run("env -u OMP_PROC_BIND -u OMP_PLACES -u GOMP_CPU_AFFINITY " + kGrevit +
            " train --bin 6,6,6 --steps 20 --warmup 10 --validation-sequences 2 --threads 2 --bind-threads on --out " +
            tmp("bind_run"));
    EXPECT_EQ(r.code, 0) << r.out;
    std::smatch m;
    ASSERT_TRUE(std::regex_search(r.out, m, std::regex("threads bound one per CPU: ([0-9]+) ([0-9]+)\n"))) << r.out;
    EXPECT_NE(m[1].str(), m[2].str());
  }
  // A training configuration larger than the machine: refused with its estimate, at once.
  const Timed t = run_timed(kGrevit + " train --bin 32,32,32 --replay 100000000 --steps 10 --out " + tmp("huge_run"));
  EXPECT_EQ(t.result.code, 1) << t.result.out;
  EXPECT_NE(t.result.out.find("memory estimate"), std::string::npos) << t.result.out;
  EXPECT_LT(t.seconds, 10);
  EXPECT_FALSE(fs::exists(tmp("huge_run")));
}

TEST(Cli, TheCheckerRefusesHostileFilesWithoutATraceback) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("chk_seqs.csv"), pl = tmp("chk_pl.csv");
  std::ofstream(seqs) << "sequence,x,y,z\n0,2,2,2\n";
  std::ofstream(pl) << "sequence,step,x,y,z,dx,dy,dz\n0,0,0,0,0,2,2,2\n";
  ASSERT_EQ(run(kChecker + " --bin 4,4,4 --sequences " + seqs + " --placements " + pl).code, 0);
  const std::string bad = tmp("chk_bad.csv");
  const std::vector<std::pair<std::string, std::string>> files{
      {"sequence,x,y,z\n0,2,2,\xff\n", "not UTF-8"},                           // a byte that is not UTF-8
      {"sequence,x,y,z\n0,2,2," + std::string(200000, '9') + "\n", "chk_bad.csv:2"},  // an over-long field
      {"sequence,x,y,z\n0,2,2,\xc2\xb2\n", "chk_bad.csv:2"},                   // a superscript two
      {"sequence,x,y,z\n0,2,2,\xd9\xa3\n", "chk_bad.csv:2"},                   // an Arabic-Indic three
  };
  for (const auto& [content, expected] : files) {
    std::ofstream(bad, std::ios::binary) << content;
    const CmdResult r = run(kChecker + " --bin 4,4,4 --sequences " + bad + " --placements " + pl);
    EXPECT_EQ(r.code, 2) << r.out;
    EXPECT_NE(r.out.find(expected), std::string::npos) << r.out;
    EXPECT_EQ(r.out.find("Traceback"), std::string::npos) << r.out;
  }
  // A huge --bin is refused at once instead of building its heightmap.
  const Timed t = run_timed(kChecker + " --bin 4,1000000000,4 --sequences " + seqs + " --placements " + pl);
  EXPECT_EQ(t.result.code, 2) << t.result.out;
  EXPECT_NE(t.result.out.find("--bin"), std::string::npos) << t.result.out;
  EXPECT_LT(t.seconds, 10);
}

// PCT's settings: every heuristic's placements under the pct and none rules (setting 3's densities
// from the file's fifth column) pass the independent checker under the same rule, and fail it under
// a stricter one.
TEST(Cli, PctSettingsPassTheIndependentCheckerUnderTheirRule) {
  REQUIRE_GREVIT();
  const auto r_check = [](const std::string& cmd, int code, const std::string& text) {
    const CmdResult c = run(cmd);
    EXPECT_EQ(c.code, code) << cmd << ": " << c.out;
    if (!text.empty()) {
      EXPECT_NE(c.out.find(text), std::string::npos) << c.out;
    }
  };
  const std::string seqs = tmp("pct_s3.csv");
  {
    std::ofstream f(seqs);
    f << "sequence,x,y,z,density\n";
    // Two sequences of PCT's items with varied densities, drawn by a fixed formula.
    for (int s = 0; s < 2; ++s)
      for (int i = 0; i < 150; ++i)
        f << s << ',' << 1 + (i * 7 + s) % 5 << ',' << 1 + (i * 3 + 2 * s) % 5 << ',' << 1 + (i * 11 + s) % 5 << ','
          << 0.05 + 0.95 * ((i * 37 + s * 11) % 100) / 100.0 << '\n';
  }
  for (const auto& [rule, orientations] : std::vector<std::pair<std::string, int>>{{"pct", 2}, {"none", 6}}) {
    for (const std::string policy : {"cp", "ep", "ems", "hm", "dbl", "hm-full", "dbl-full"}) {
      const std::string pl = tmp("pl_pct_" + rule + "_" + policy + ".csv");
      const std::string common = " --bin 10,10,10 --orientations " + std::to_string(orientations);
      CmdResult r = run(kGrevit + " eval --policy " + policy + " --sequences " + seqs + common + " --stability " + rule +
                        " --placements " + pl);
      ASSERT_EQ(r.code, 0) << r.out;
      EXPECT_NE(r.out.find(rule + " stability"), std::string::npos) << r.out;
      r = run(kChecker + " --sequences " + seqs + " --placements " + pl + common + " --stability " + rule);
      EXPECT_EQ(r.code, 0) << policy << " under " << rule << ": " << r.out;
    }
  }
  // A hand-built tower the checker must judge as the C++ rule does: a plank B overhanging its
  // support A, then a box C on the overhang. At density 1, C would tip B (refused by PCT's rule, fine
  // without one); at density 0.5, B holds.
  for (const auto& [density, pct_code] : std::vector<std::pair<std::string, int>>{{"1", 1}, {"0.5", 0}}) {
    const std::string tower = tmp("tower.csv"), placed = tmp("tower_placements.csv");
    std::ofstream(tower) << "sequence,x,y,z,density\n0,2,2,1,1\n0,3,2,1,1\n0,1,2,3," << density << "\n";
    std::ofstream(placed) << "sequence,step,x,y,z,dx,dy,dz\n0,0,0,0,0,2,2,1\n0,1,0,0,1,3,2,1\n0,2,2,0,2,1,2,3\n";
    const std::string files = " --sequences " + tower + " --placements " + placed + " --bin 6,2,10 --orientations 2";
    r_check(kChecker + files + " --stability pct", pct_code, pct_code ? "unstable under PCT's rule" : "");
    r_check(kChecker + files + " --stability none", 0, "");
    r_check(kChecker + files + " --stability zhao", 1, "unstable: 4 of 6 cells supported");
  }
}

TEST(Cli, BadStabilityRulesDensitiesAndModelRulesAreRefusedByName) {
  REQUIRE_GREVIT();
  const std::string seqs = kSource + "/data/random_10x10x10.csv";
  CmdResult r = run(kGrevit + " eval --policy hm --sequences " + seqs + " --bin 10,10,10 --stability wobbly");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("--stability"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("'wobbly'"), std::string::npos) << r.out;
  for (const std::string density : {"0", "-0.5", "nan", "inf", "heavy", ""}) {
    const std::string bad = tmp("bad_density.csv");
    std::ofstream(bad) << "sequence,x,y,z,density\n0,2,2,2,0.5\n0,3,3,3," << density << "\n";
    r = run(kGrevit + " eval --policy hm --sequences " + bad + " --bin 10,10,10 --stability pct");
    EXPECT_EQ(r.code, 1) << density << ": " << r.out;
    EXPECT_NE(r.out.find(":3: density"), std::string::npos) << density << ": " << r.out;
    EXPECT_NE(r.out.find("positive number"), std::string::npos) << r.out;
  }
  // The shipped models were trained under zhao: another rule needs --any-stability.
  const std::string model = kSource + "/models/grevit-bin10.safetensors";
  r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + seqs +
          " --count 2 --bin 10,10,10 --stability none");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("trained under the zhao stability rule, not none"), std::string::npos) << r.out;
  r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + seqs +
          " --count 2 --bin 10,10,10 --stability none --any-stability");
  EXPECT_EQ(r.code, 0) << r.out;
  // TD training cannot judge the pct rule on rebuilt states, and says so before it starts.
  r = run(kGrevit + " train --bin 10,10,10 --stability pct --steps 10 --out " + tmp("pct_td_run"));
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find("--targets rollout"), std::string::npos) << r.out;
}

TEST(Cli, GenStreamsItsSequencesBoundsTheirTotalAndWritesWholeFiles) {
  REQUIRE_GREVIT();
  const std::string items = tmp("long.json");
  { std::ofstream(items) << R"({"kind": "uniform", "sides": [1, 2], "length": 1000})"; }
  const std::string gen = kGrevit + " gen --items " + items + " --bin 10,10,10 --seed 4 ";
  // What gen writes is the set items.sequences() draws.
  const std::string small = tmp("gen_small.csv");
  ASSERT_EQ(run(gen + "--count 5 --out " + small).code, 0);
  const auto expected = grevit::bpp::ItemDistribution::read_file(items).sequences(grevit::bpp::Bin{10, 10, 10}, 5, 4);
  EXPECT_EQ(grevit::bpp::read_sequences_file(small), expected);
  // 3,000,000 blocks (36 MB held whole) in a 30 MB address space: written as they are drawn.
  const std::string big = tmp("gen_big.csv");
  CmdResult r = run("bash -c 'ulimit -v 30000; exec " + gen + "--count 3000 --out " + big + "'");
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("3000000 blocks"), std::string::npos) << r.out;
  fs::remove(big);
  // 1,000,000 x 1000 blocks are refused up front (they ran for hours).
  r = run("timeout 20 " + gen + "--count 1000000 --out " + big);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("can hold 1000000000 blocks; a file holds at most 100000000"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(big));
  // A write that fails (a file-size limit, as a full disk) leaves the old file and no other.
  { std::ofstream(big) << "the old file"; }
  r = run("bash -c 'ulimit -f 8; exec " + gen + "--count 50 --out " + big + "'");
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find(big + ": write failed"), std::string::npos) << r.out;
  std::ifstream in(big);
  EXPECT_EQ(std::string(std::istreambuf_iterator<char>(in), {}), "the old file");
  for (const auto& e : fs::directory_iterator(scratch_dir()))
    EXPECT_EQ(e.path().filename().string().find("gen_big.csv.tmp"), std::string::npos) << e.path();
  // Devices are written in place (never replaced by a renamed file).
  EXPECT_EQ(run(gen + "--count 2 --out /dev/null").code, 0);
  EXPECT_TRUE(fs::is_character_file("/dev/null"));
}

// Sixty hostile variants of the shipped model (truncations, header lengths, damaged JSON, deep
// nesting, huge shapes and offsets, duplicate and non-finite values, flipped bytes): each is
// refused with exit 1, or loads and plays (exit 0), never a crash, in at most 2 s of CPU time
// (measured on the child process, so a busy machine does not count against it).
TEST(Cli, SixtyHostileModelFilesEachEndWithinTwoSeconds) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("hostile60_seqs.csv");
  ASSERT_EQ(run(kGrevit + " gen --data random --bin 10,10,10 --count 1 --seed 3 --out " + seqs).code, 0);
  std::ifstream in(kSource + "/models/grevit-bin10.safetensors", std::ios::binary);
  const std::string good((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_GT(good.size(), 1000u);
  uint64_t n = 0;
  std::memcpy(&n, good.data(), 8);
  const std::string header = good.substr(8, static_cast<size_t>(n)), data = good.substr(8 + static_cast<size_t>(n));
  const auto with_header = [&](const std::string& h) {
    std::string f(8, '\0');
    const uint64_t len = h.size();
    std::memcpy(f.data(), &len, 8);
    return f + h + data;
  };
  const auto with_length = [&](uint64_t len) {
    std::string f = good;
    std::memcpy(f.data(), &len, 8);
    return f;
  };
  const auto replaced = [&](const std::string& from, const std::string& to) {
    std::string h = header;
    const size_t at = h.find(from);
    if (at != std::string::npos) h.replace(at, from.size(), to);
    return with_header(h);
  };
  std::vector<std::string> files;
  for (size_t cut : {size_t{0}, size_t{4}, size_t{8}, size_t{9}, size_t{100}, 8 + static_cast<size_t>(n) - 1,
                     8 + static_cast<size_t>(n), 8 + static_cast<size_t>(n) + 1, good.size() / 2, good.size() - 1})
    files.push_back(good.substr(0, cut));
  for (uint64_t len : {uint64_t{0}, uint64_t{1}, uint64_t{2}, n - 1, n + 1, n + 8, uint64_t{good.size()},
                       uint64_t{100000000}, uint64_t{1} << 40, ~uint64_t{0}})
    files.push_back(with_length(len));
  files.push_back(with_header(std::string(header.size(), '{')));
  files.push_back(with_header(std::string(100000, '[') + std::string(100000, ']')));
  files.push_back(with_header(header.substr(0, header.size() / 2)));
  files.push_back(with_header("[]"));
  files.push_back(with_header("null"));
  files.push_back(with_header("{}"));
  files.push_back(with_header(std::string("{\"a\":") + std::string(50000, '[') + std::string(50000, ']') + "}"));
  files.push_back(replaced("\"F32\"", "\"F64\""));
  files.push_back(replaced("\"F32\"", "\"BF16\""));
  files.push_back(replaced("\"F32\"", "7"));
  files.push_back(replaced("\"shape\":[", "\"shape\":[4611686018427387904,"));
  files.push_back(replaced("\"shape\":[", "\"shape\":[-1,"));
  files.push_back(replaced("\"shape\":[", "\"shape\":[1e300,"));
  files.push_back(replaced("\"data_offsets\":[", "\"data_offsets\":[99999999999,"));
  files.push_back(replaced("\"data_offsets\":[0,", "\"data_offsets\":[4,"));
  files.push_back(replaced("\"data_offsets\":[", "\"data_offsets\":[-8,"));
  files.push_back(replaced("\"data_offsets\":[", "\"data_offsets\":\"x\",\"y\":["));
  files.push_back(replaced("\"__metadata__\":{", "\"__metadata__\":{\"critic.layers\":\"3\","));  // a duplicate key
  files.push_back(replaced("\"__metadata__\":{", "\"__metadata__\":{\"items\":\"" + std::string(20000, '[') + "\","));
  files.push_back(replaced("\"__metadata__\":{", "\"__metadata__\":{\"stability\":\"wobbly\","));
  files.push_back(replaced("\"__metadata__\":{", "\"__metadata__\":{\"x\":" + std::string(1000, '[') + std::string(1000, ']') + ","));
  files.push_back(replaced("\"critic.features\":\"64\"", "\"critic.features\":\"-64\""));
  files.push_back(replaced("\"critic.heads\":\"4\"", "\"critic.heads\":\"0\""));
  files.push_back(replaced("\"critic.patch_side\":\"5\"", "\"critic.patch_side\":\"100000\""));
  files.push_back(replaced("\"critic.height_scale\":\"10\"", "\"critic.height_scale\":\"NaN\""));
  files.push_back(replaced("\"format\":\"grevit-critic-1\"", "\"format\":\"grevit-critic-9\""));
  files.push_back(replaced("\"num_orientations\":\"6\"", "\"num_orientations\":\"5\""));
  {
    std::string many = "{";
    for (int i = 0; i < 100000; ++i) many += "\"t" + std::to_string(i) + "\":{\"dtype\":\"F32\",\"shape\":[0],\"data_offsets\":[0,0]},";
    files.push_back(with_header(many + "\"__metadata__\":{}}"));
  }
  // Non-finite weights, and bytes flipped across the header and the data.
  for (const uint32_t bits : {0x7fc00000u, 0x7f800000u, 0xff800000u}) {
    std::string f = good;
    std::memcpy(f.data() + 8 + n + 4 * 17, &bits, 4);
    files.push_back(f);
  }
  for (size_t k = 0; files.size() < 60; ++k) {
    std::string f = good;
    f[(k * 7919 + 13) % f.size()] ^= static_cast<char>(1 + k % 255);
    files.push_back(f);
  }
  ASSERT_EQ(files.size(), 60u);
  const std::string model = tmp("hostile60.safetensors");
  int refused = 0;
  for (size_t i = 0; i < files.size(); ++i) {
    std::ofstream(model, std::ios::binary) << files[i];
    rusage before{}, after{};
    getrusage(RUSAGE_CHILDREN, &before);
    const CmdResult r = run(kGrevit + " eval --policy grevit --sequences " + seqs + " --bin 10,10,10 --model " + model);
    getrusage(RUSAGE_CHILDREN, &after);
    const auto seconds = [](const rusage& u) {
      return static_cast<double>(u.ru_utime.tv_sec + u.ru_stime.tv_sec) + (u.ru_utime.tv_usec + u.ru_stime.tv_usec) / 1e6;
    };
    EXPECT_TRUE(r.code == 0 || r.code == 1) << "file " << i << ": exit " << r.code << ": " << r.out.substr(0, 300);
    EXPECT_LE(seconds(after) - seconds(before), 2.0) << "file " << i << ": " << r.out.substr(0, 300);
    if (r.code == 1) {
      ++refused;
      EXPECT_NE(r.out.find("error"), std::string::npos) << "file " << i << ": " << r.out.substr(0, 300);
    }
  }
  // The damaged headers and lengths are all refused; some flipped data bytes leave a model that loads.
  std::cout << refused << " of " << files.size() << " hostile model files refused\n";
  EXPECT_GE(refused, 45);
}

TEST(Cli, ResolutionMmPlaysTheCellsOfABinAndBoxesInMillimetres) {
  REQUIRE_GREVIT();
  // The first 20 CUT-2 sequences of bin 10, each side as millimetres a little short of whole
  // cells of 25 mm (b * 25 - 3.5): rounded up they are the cells again; the bin 260 x 250 x 251 mm
  // is 10 x 10 x 10 cells.
  const grevit::bpp::Bin bin10{10, 10, 10};
  grevit::bpp::SequenceSet cells =
      grevit::bpp::read_sequences_file(kSource + "/data/cut2_10x10x10.csv", bin10);
  cells.resize(20);
  const std::string cells_file = tmp("mm_cells.csv"), mm_file = tmp("mm_boxes.csv");
  grevit::bpp::write_sequences_file(cells_file, cells);
  {
    std::ofstream out(mm_file);
    out << "sequence,x,y,z\n";
    for (size_t s = 0; s < cells.size(); ++s)
      for (const auto& b : cells[s]) out << s << ',' << b.x * 25 - 3.5 << ',' << b.y * 25 - 3.5 << ',' << b.z * 25 - 3.5 << '\n';
  }
  const std::string pl_cells = tmp("mm_pl_cells.csv"), pl_mm = tmp("mm_pl_mm.csv");
  CmdResult a = run(kGrevit + " eval --policy hm-full --sequences " + cells_file + " --bin 10,10,10 --placements " + pl_cells);
  ASSERT_EQ(a.code, 0) << a.out;
  CmdResult b = run(kGrevit + " eval --policy hm-full --sequences " + mm_file +
                    " --bin 260,250,251 --resolution-mm 25 --placements " + pl_mm);
  ASSERT_EQ(b.code, 0) << b.out;
  EXPECT_NE(b.out.find("25 mm per cell"), std::string::npos) << b.out;
  EXPECT_NE(b.out.find("bin 10x10x10"), std::string::npos) << b.out;
  // The same packing ratio (of the grid) in the table...
  const auto ratio_of = [](const std::string& out) { return out.substr(out.find("| hm-full |"), 30); };
  EXPECT_EQ(ratio_of(a.out), ratio_of(b.out));
  // ...and the same placements, in millimetres: every coordinate and extent times 25.
  std::istringstream cells_rows(file_text(pl_cells)), mm_rows(file_text(pl_mm));
  std::string c_line, m_line;
  size_t rows = 0;
  while (std::getline(cells_rows, c_line)) {
    ASSERT_TRUE(std::getline(mm_rows, m_line));
    if (rows++ == 0) {
      EXPECT_EQ(c_line, m_line);  // the header
      continue;
    }
    std::istringstream c(c_line), m(m_line);
    std::string cv, mv;
    for (int k = 0; std::getline(c, cv, ','); ++k) {
      ASSERT_TRUE(std::getline(m, mv, ','));
      EXPECT_EQ(std::stod(mv), k < 2 ? std::stod(cv) : std::stod(cv) * 25) << c_line << " / " << m_line;
    }
  }
  EXPECT_GT(rows, 20u);
  EXPECT_FALSE(std::getline(mm_rows, m_line));
  // The checker passes the cells; render and view read the millimetre placements back.
  CmdResult r = run(kChecker + " --sequences " + cells_file + " --placements " + pl_cells + " --bin 10,10,10");
  EXPECT_EQ(r.code, 0) << r.out;
  const std::string mm_flags = " --sequences " + mm_file + " --placements " + pl_mm + " --bin 260,250,251 --resolution-mm 25";
  r = run(kGrevit + " render" + mm_flags + " --sequence-ids 0,1 --out " + tmp("mm.svg"));
  EXPECT_EQ(r.code, 0) << r.out;
  const std::string svg_mm = file_text(tmp("mm.svg"));
  r = run(kGrevit + " render --sequences " + cells_file + " --placements " + pl_cells +
          " --bin 10,10,10 --sequence-ids 0,1 --labels mm_pl_mm --out " + tmp("cells.svg"));
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(svg_mm, file_text(tmp("cells.svg")));  // the same picture: the same cells
  r = run(kGrevit + " view" + mm_flags + " --out " + tmp("mm.html"));
  EXPECT_EQ(r.code, 0) << r.out;
  // Placements of another grid are not whole cells of this one.
  r = run(kGrevit + " render --sequences " + mm_file + " --placements " + pl_mm +
          " --bin 260,250,251 --resolution-mm 20 --out " + tmp("mm20.svg"));
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find("is not a whole number of cells of 20 mm"), std::string::npos) << r.out;
}

TEST(Cli, ResolutionMmRefusesSizesAndGridsOutsideTheLimitsNamingTheFlagOrField) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("mm_refusals.csv");
  std::ofstream(seqs) << "sequence,x,y,z\n0,300,200,240\n0,100,100,100\n";
  const std::string eval = kGrevit + " eval --policy hm-full --sequences ";
  const std::vector<std::tuple<std::string, int, std::vector<std::string>>> cases{
      {eval + seqs + " --bin 2600,800,1500 --resolution-mm 25", 2, {"'--bin[0]' 2600 mm", "104 cells", "kMaxBinSide"}},
      {eval + seqs + " --bin 1200,800,6400 --resolution-mm 25", 2, {"'--bin[2]'", "256 cells", "kMaxBinHeight"}},
      {eval + seqs + " --bin 1200,800,1500 --resolution-mm 5", 2, {"'--bin[0]'", "240 cells", "at least 12 mm per cell"}},
      {eval + seqs + " --bin 1200,800,1500 --resolution-mm 0", 2, {"'--resolution-mm' 0", "positive number"}},
      {eval + seqs + " --bin 1200,800,1500 --resolution-mm -25", 2, {"'--resolution-mm' -25"}},
      {eval + seqs + " --bin 1200,800,1500 --resolution-mm abc", 2, {"--resolution-mm 'abc'"}},
      {eval + seqs + " --bin 1200,-800,1500 --resolution-mm 25", 2, {"'--bin[1]' -800", "positive number of millimetres"}},
      {eval + seqs + " --bin 1200,800 --resolution-mm 25", 2, {"'--bin' '1200,800'", "X,Y,Z"}},
      {kGrevit + " eval --policy hm-full --data random --bin 250,250,250 --resolution-mm 25", 2, {"--resolution-mm", "in cells"}},
      // 300 x 200 x 240 mm is 12 x 8 x 10 cells: larger than a bin of 250 x 250 x 250 mm (10 cells) every way.
      {eval + seqs + " --bin 250,250,250 --resolution-mm 25", 1, {"mm_refusals.csv:2", "rounded up to cells of 25 mm"}},
  };
  for (const auto& [cmd, code, said] : cases) {
    const CmdResult r = run(cmd);
    EXPECT_EQ(r.code, code) << cmd << "\n" << r.out;
    for (const auto& s : said) EXPECT_NE(r.out.find(s), std::string::npos) << cmd << "\n" << r.out;
  }
  for (const std::string row : {"0,300,0,240", "0,300,-2,240", "0,300,abc,240", "0,300,nan,240"}) {
    std::ofstream(seqs) << "sequence,x,y,z\n" << row << "\n";
    const CmdResult r = run(eval + seqs + " --bin 1200,800,1500 --resolution-mm 25");
    EXPECT_EQ(r.code, 1) << row << "\n" << r.out;
    EXPECT_NE(r.out.find("mm_refusals.csv:2"), std::string::npos) << row << "\n" << r.out;
    EXPECT_NE(r.out.find(row.find("abc") != std::string::npos || row.find("nan") != std::string::npos ? ": y '" : "'y'"),
              std::string::npos)
        << row << "\n" << r.out;
  }
}

TEST(Cli, TheAnyBinModelPlaysFlushPlacementsOnALargeBinAndTheOverrideIsChecked) {
  REQUIRE_GREVIT();
  const std::string model = kSource + "/models/grevit-anybin.safetensors";
  const std::string seqs = tmp("anybin30.csv");
  CmdResult r = run(kGrevit + " gen --items " + kSource + "/data/items/anybin-scaled.json --bin 30,30,30 --count 2 --seed 7 --out " + seqs);
  ASSERT_EQ(r.code, 0) << r.out;
  std::map<std::string, std::string> placed;
  for (const std::string flush : {"", "on", "off"}) {
    const std::string pl = tmp("anybin30_" + flush + ".csv");
    r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + seqs + " --bin 30,30,30 --placements " +
            pl + (flush.empty() ? "" : " --flush-placements " + flush));
    ASSERT_EQ(r.code, 0) << r.out;
    r = run(kChecker + " --sequences " + seqs + " --placements " + pl + " --bin 30,30,30");
    EXPECT_EQ(r.code, 0) << flush << ": " << r.out;
    std::ifstream in(pl);
    placed[flush] = std::string(std::istreambuf_iterator<char>(in), {});
  }
  EXPECT_EQ(placed[""], placed["on"]);   // the model's own setting is on
  EXPECT_NE(placed["on"], placed["off"]);  // and it changes the decisions
  r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + seqs + " --bin 30,30,30 --flush-placements yes");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--flush-placements: expected on or off, got 'yes'"), std::string::npos) << r.out;
  // tools/model_metadata.py: a copy with the setting off plays as --flush-placements off; a bad
  // value written into the file is refused by the loader, naming the key.
  const std::string copy = tmp("anybin_off.safetensors"), pl = tmp("anybin30_copy.csv");
  fs::copy_file(model, copy, fs::copy_options::overwrite_existing);
  r = run("python3 " + kSource + "/tools/model_metadata.py " + copy + " --set critic.flush_placements=0");
  ASSERT_EQ(r.code, 0) << r.out;
  r = run("python3 " + kSource + "/tools/model_metadata.py " + copy);
  EXPECT_NE(r.out.find("critic.flush_placements=0"), std::string::npos) << r.out;
  r = run(kGrevit + " eval --policy grevit --model " + copy + " --sequences " + seqs + " --bin 30,30,30 --placements " + pl);
  ASSERT_EQ(r.code, 0) << r.out;
  {
    std::ifstream in(pl);
    EXPECT_EQ(std::string(std::istreambuf_iterator<char>(in), {}), placed["off"]);
  }
  r = run("python3 " + kSource + "/tools/model_metadata.py " + copy + " --set critic.flush_placements=2");
  ASSERT_EQ(r.code, 0) << r.out;
  r = run(kGrevit + " eval --policy grevit --model " + copy + " --sequences " + seqs + " --bin 30,30,30");
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find("flush_placements"), std::string::npos) << r.out;
  r = run("python3 " + kSource + "/tools/model_metadata.py " + copy + " --set novalue");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("expected KEY=VALUE"), std::string::npos) << r.out;
}

TEST(Cli, TheAnyBinModelPlaysABinThreeTimesLargerWithBoxesThreeTimesLargerExactlyAsTheSmallOne) {
  REQUIRE_GREVIT();
  const std::string model = kSource + "/models/grevit-anybin.safetensors";
  const std::string small = tmp("lattice10.csv"), large = tmp("lattice30.csv");
  CmdResult r = run(kGrevit + " gen --items " + kSource + "/data/items/anybin-scaled.json --bin 10,10,10 --count 3 --seed 31 --out " + small);
  ASSERT_EQ(r.code, 0) << r.out;
  // The same sequences with every side times three.
  auto rows_of = [](const std::string& path) {
    std::ifstream in(path);
    std::vector<std::vector<int>> rows;
    std::string line;
    std::getline(in, line);  // header
    while (std::getline(in, line)) {
      std::vector<int> row;
      std::stringstream fields(line);
      for (std::string f; std::getline(fields, f, ',');) row.push_back(std::stoi(f));
      rows.push_back(row);
    }
    return rows;
  };
  {
    std::ofstream out(large);
    out << "sequence,x,y,z\n";
    for (const auto& row : rows_of(small)) out << row[0] << ',' << 3 * row[1] << ',' << 3 * row[2] << ',' << 3 * row[3] << '\n';
  }
  const std::string p10 = tmp("lattice10_pl.csv"), p30 = tmp("lattice30_pl.csv"), p30_off = tmp("lattice30_off.csv");
  r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + small + " --bin 10,10,10 --placements " + p10);
  ASSERT_EQ(r.code, 0) << r.out;
  r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + large + " --bin 30,30,30 --placements " + p30);
  ASSERT_EQ(r.code, 0) << r.out;
  r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + large +
          " --bin 30,30,30 --lattice-reading off --placements " + p30_off);
  ASSERT_EQ(r.code, 0) << r.out;
  r = run(kChecker + " --sequences " + large + " --placements " + p30 + " --bin 30,30,30");
  EXPECT_EQ(r.code, 0) << r.out;
  // sequence, step, x, y, z, dx, dy, dz: every placement on the large bin is the small one's times three.
  const auto a = rows_of(p10), b = rows_of(p30), c = rows_of(p30_off);
  ASSERT_EQ(a.size(), b.size());
  ASSERT_GT(a.size(), 20u);
  for (size_t i = 0; i < a.size(); ++i)
    for (size_t j = 0; j < a[i].size(); ++j) ASSERT_EQ(b[i][j], j < 2 ? a[i][j] : 3 * a[i][j]) << "row " << i;
  EXPECT_NE(b, c);  // read cell by cell, the large bin is played otherwise
  r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + large + " --bin 30,30,30 --lattice-reading 1");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--lattice-reading: expected on or off, got '1'"), std::string::npos) << r.out;
  r = run(kGrevit + " eval --policy grevit --model " + model + " --sequences " + large + " --bin 30,30,30 --critic-symmetries 9");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("--critic-symmetries '9': expected an integer in 1..8"), std::string::npos) << r.out;
}
