// The service's logic without HTTP: the journal format, and bins played, journalled, restored.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "bpp/error.h"
#include "bpp/heuristics.h"
#include "bpp/sequences.h"
#include "service/bin_service.h"
#include "service/journal.h"

namespace fs = std::filesystem;
using grevit::service::BinService;
using grevit::service::RequestError;
using grevit::service::ServiceConfig;
using nlohmann::json;
namespace bpp = grevit::bpp;

namespace {

fs::path fresh_dir(const std::string& name) {
  const fs::path d = fs::path(GREVIT_BINARY_DIR) / ("test_service_" + std::to_string(getpid())) / name;
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

const bpp::SequenceSet& cut2() {
  static const bpp::SequenceSet set =
      bpp::read_sequences_file(std::string(GREVIT_SOURCE_DIR) + "/data/cut2_10x10x10.csv", bpp::Bin{10, 10, 10});
  return set;
}

json block_json(const bpp::Block& b) { return json::array({b.x, b.y, b.z}); }

// Places blocks [from, to) of `seq` in bin `id`, with their step numbers; returns the answers.
std::vector<json> place_range(BinService& s, const std::string& id, const std::vector<bpp::Block>& seq, size_t from,
                              size_t to) {
  std::vector<json> answers;
  for (size_t i = from; i < to && i < seq.size(); ++i) {
    answers.push_back(s.place(id, {{"block", block_json(seq[i])}, {"step", i}}));
    if (!answers.back()["placed"].get<bool>()) break;
  }
  return answers;
}

// The placements a bin reports, as bpp::Placement.
std::vector<bpp::Placement> placements_of(const BinService& s, const std::string& id) {
  std::vector<bpp::Placement> out;
  const json d = s.describe(id);
  for (const auto& p : d["placements"]) {
    const auto e = p["extents"];
    out.push_back({p["x"], p["y"], p["z"], e[0], e[1], e[2], p["orientation"], p["action"]});
  }
  return out;
}

}  // namespace

TEST(Journal, ReadsBackWhatWasAppended) {
  const fs::path dir = fresh_dir("journal_roundtrip");
  const std::string path = (dir / "a.journal").string();
  {
    grevit::service::JournalWriter w(path);
    for (int i = 0; i < 5; ++i) w.append({{"step", i}, {"text", "line\nbreak \"quoted\""}});
  }
  const auto c = grevit::service::read_journal(path);
  ASSERT_EQ(c.records.size(), 5u);
  EXPECT_FALSE(c.torn_tail);
  EXPECT_EQ(c.records[3]["step"], 3);
  EXPECT_EQ(c.records[4]["text"], "line\nbreak \"quoted\"");
  EXPECT_EQ(c.valid_bytes, fs::file_size(path));
}

TEST(Journal, DropsATornLastLineAndRefusesDamageInTheMiddle) {
  const fs::path dir = fresh_dir("journal_torn");
  const std::string path = (dir / "a.journal").string();
  {
    grevit::service::JournalWriter w(path);
    w.append({{"step", 0}});
    w.append({{"step", 1}});
  }
  const size_t whole = fs::file_size(path);
  const std::string third = grevit::service::journal_line({{"step", 2}});
  // Every cut of the third line short of its newline reads as two records and a torn tail.
  for (size_t cut = 1; cut < third.size(); ++cut) {
    fs::resize_file(path, whole);
    std::ofstream(path, std::ios::app) << third.substr(0, cut);
    const auto c = grevit::service::read_journal(path);
    EXPECT_EQ(c.records.size(), 2u) << "cut at " << cut;
    EXPECT_TRUE(c.torn_tail) << "cut at " << cut;
    EXPECT_EQ(c.valid_bytes, whole);
  }
  // A complete line with a flipped payload byte fails its checksum: torn when last...
  std::string flipped = third;
  flipped[12] = flipped[12] == '2' ? '3' : '2';
  fs::resize_file(path, whole);
  std::ofstream(path, std::ios::app) << flipped;
  EXPECT_TRUE(grevit::service::read_journal(path).torn_tail);
  EXPECT_EQ(grevit::service::read_journal(path).records.size(), 2u);
  // ...and damage when more records follow it.
  std::ofstream(path, std::ios::app) << third;
  EXPECT_THROW(grevit::service::read_journal(path), bpp::InputError);
  // Reopening for append cuts a torn tail first, so the next record follows whole ones.
  fs::resize_file(path, whole);
  std::ofstream(path, std::ios::app) << third.substr(0, 7);
  {
    grevit::service::JournalWriter w(path, grevit::service::read_journal(path).valid_bytes);
    w.append({{"step", 2}});
  }
  const auto c = grevit::service::read_journal(path);
  EXPECT_FALSE(c.torn_tail);
  ASSERT_EQ(c.records.size(), 3u);
  EXPECT_EQ(c.records[2]["step"], 2);
}

TEST(BinService, PlaysLikeRunEpisodeForEveryHeuristic) {
  BinService service(ServiceConfig{});
  for (const auto& name : bpp::heuristic_names()) {
    for (size_t s = 0; s < 20; ++s) {
      const auto& seq = cut2()[s];
      const std::string id = service.create({{"bin", {10, 10, 10}}, {"policy", name}})["id"];
      place_range(service, id, seq, 0, seq.size());
      auto policy = bpp::make_heuristic(name);
      const auto expected = bpp::run_episode(*policy, bpp::Bin{10, 10, 10}, seq);
      EXPECT_EQ(placements_of(service, id), expected.placements) << name << " sequence " << s;
      EXPECT_DOUBLE_EQ(service.describe(id)["ratio"].get<double>(), expected.ratio);
    }
  }
}

TEST(BinService, ARestartOnTheJournalContinuesEveryBinExactly) {
  const fs::path dir = fresh_dir("restart");
  ServiceConfig config;
  config.journal_dir = dir.string();
  // EP and EMS keep state between decisions (their point and space lists): a replay that skipped
  // observe() would continue differently.
  const std::vector<std::string> policies = {"ep", "ems", "hm-full", "cp"};
  std::vector<std::string> ids;
  std::vector<json> before;
  {
    BinService service(config);
    for (size_t k = 0; k < policies.size(); ++k) {
      ids.push_back(service.create({{"bin", {10, 10, 10}}, {"policy", policies[k]}})["id"]);
      place_range(service, ids[k], cut2()[k], 0, 7);
      before.push_back(service.describe(ids[k]));
    }
    const std::string gone = service.create({{"bin", {10, 10, 10}}})["id"];
    service.remove(gone);
  }
  // A torn append on one bin: dropped on restart (its request was never answered).
  std::ofstream(dir / (ids[0] + ".journal"), std::ios::app) << "1234abcd {\"type\":\"pla";
  BinService restored(config);
  EXPECT_EQ(restored.recovery().bins, policies.size());
  EXPECT_EQ(restored.recovery().placements, 7 * policies.size());
  EXPECT_EQ(restored.recovery().torn_tails, 1u);
  EXPECT_EQ(restored.list()["bins"].size(), policies.size());
  for (size_t k = 0; k < policies.size(); ++k) {
    EXPECT_EQ(restored.describe(ids[k]), before[k]) << policies[k];
    const auto& seq = cut2()[k];
    // A retried request of an already placed step gets the recorded answer, nothing new.
    EXPECT_EQ(restored.place(ids[k], {{"block", block_json(seq[6])}, {"step", 6}})["x"], before[k]["placements"][6]["x"]);
    EXPECT_EQ(restored.describe(ids[k])["steps"], 7);
    place_range(restored, ids[k], seq, 7, seq.size());
    auto policy = bpp::make_heuristic(policies[k]);
    EXPECT_EQ(placements_of(restored, ids[k]), bpp::run_episode(*policy, bpp::Bin{10, 10, 10}, seq).placements)
        << policies[k];
  }
}

TEST(BinService, StepsMakePlacementsIdempotentAndClosedBinsStayClosed) {
  BinService service(ServiceConfig{});
  const std::string id = service.create({{"bin", {2, 2, 2}}, {"policy", "hm-full"}, {"id", "small"}})["id"];
  EXPECT_EQ(id, "small");
  // The same create again is the same bin; other settings under that id are refused.
  EXPECT_FALSE(service.create({{"bin", {2, 2, 2}}, {"policy", "hm-full"}, {"id", "small"}})["created"].get<bool>());
  EXPECT_THROW(service.create({{"bin", {2, 2, 3}}, {"id", "small"}}), RequestError);
  const json first = service.place(id, {{"block", {2, 2, 2}}, {"step", 0}});
  EXPECT_TRUE(first["placed"].get<bool>());
  EXPECT_EQ(service.place(id, {{"block", {2, 2, 2}}, {"step", 0}}), first);
  try {
    service.place(id, {{"block", {1, 2, 2}}, {"step", 0}});
    ADD_FAILURE() << "a different block at a placed step was accepted";
  } catch (const RequestError& e) {
    EXPECT_EQ(e.status(), 409);
  }
  const json closing = service.place(id, {{"block", {1, 1, 1}}, {"step", 1}});
  EXPECT_FALSE(closing["placed"].get<bool>());
  EXPECT_TRUE(closing["closed"].get<bool>());
  EXPECT_EQ(service.place(id, {{"block", {1, 1, 1}}, {"step", 1}}), closing);
  try {
    service.place(id, {{"block", {1, 1, 1}}});
    ADD_FAILURE() << "a closed bin took a block";
  } catch (const RequestError& e) {
    EXPECT_EQ(e.status(), 409);
  }
  EXPECT_EQ(service.describe(id)["placements"].size(), 1u);
  EXPECT_TRUE(service.describe(id)["closed"].get<bool>());
}

TEST(BinService, RefusesAJournalInUseOrDamagedInTheMiddle) {
  const fs::path dir = fresh_dir("refuse");
  ServiceConfig config;
  config.journal_dir = dir.string();
  std::string id;
  {
    BinService service(config);
    EXPECT_THROW(BinService second(config), bpp::InputError);  // one service per journal folder
    id = service.create({{"bin", {10, 10, 10}}, {"policy", "hm-full"}})["id"];
    place_range(service, id, cut2()[0], 0, 3);
  }
  // A line of the middle changed on disk: the service refuses to start rather than misread it.
  const fs::path path = dir / (id + ".journal");
  std::string text;
  {
    std::ifstream in(path);
    std::stringstream ss;
    ss << in.rdbuf();
    text = ss.str();
  }
  const size_t second_line = text.find('\n') + 1;
  text[second_line + 12] = text[second_line + 12] == '1' ? '2' : '1';
  std::ofstream(path, std::ios::trunc) << text;
  try {
    BinService damaged(config);
    ADD_FAILURE() << "a damaged journal was accepted";
  } catch (const bpp::InputError& e) {
    EXPECT_NE(std::string(e.what()).find(id + ".journal:2"), std::string::npos) << e.what();
  }
}
