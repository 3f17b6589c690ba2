// The service's logic without HTTP: the journal format, and bins played, journalled, restored.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <thread>

#include "bpp/error.h"
#include "bpp/heuristics.h"
#include "bpp/sequences.h"
#include "service/bin_service.h"
#include "service/journal.h"
#include "service/request_json.h"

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

// --- hardening (issue 31) ---

namespace {

const std::string kModelFile = std::string(GREVIT_SOURCE_DIR) + "/models/grevit-bin10.safetensors";

int status_of(const std::function<void()>& request) {
  try {
    request();
  } catch (const RequestError& e) {
    return e.status();
  }
  return 200;
}

}  // namespace

TEST(RequestJson, RefusesDeepNestingDuplicateKeysAndOverflowingNumbersAsBadRequests) {
  using grevit::service::parse_request_json;
  EXPECT_EQ(parse_request_json(R"({"bin":[1,2,3],"preview":[[1,1,1]]})")["bin"][2], 3);
  auto message = [](const std::string& body) {
    try {
      parse_request_json(body);
    } catch (const RequestError& e) {
      EXPECT_EQ(e.status(), 400);
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  // 100,000 levels: nlohmann would parse them (it does not recurse) but every dump of the value
  // in a message recursed once per level and overflowed the stack.
  const std::string deep = "{\"bin\":" + std::string(100000, '[') + std::string(100000, ']') + "}";
  EXPECT_NE(message(deep).find("deeper than 16 levels"), std::string::npos) << message(deep);
  EXPECT_EQ(message("{\"a\":" + std::string(15, '[') + std::string(15, ']') + "}"), "accepted");
  EXPECT_NE(message(R"({"bin":[1,1,1],"bin":[2,2,2]})").find("\"bin\" appears twice"), std::string::npos);
  EXPECT_NE(message(R"({"a":{"k":1,"k":2}})").find("appears twice"), std::string::npos);
  EXPECT_EQ(message(R"({"a":{"k":1},"b":{"k":2}})"), "accepted");  // one key per object, not per body
  EXPECT_NE(message(R"({"bin":[1e400,1,1]})").find("number overflow"), std::string::npos);
  EXPECT_NE(message("{\"bin\":").find("malformed JSON"), std::string::npos);
}

TEST(BinService, MessagesEchoRequestTextEscapedNotCutAtANul) {
  BinService service(ServiceConfig{});
  try {
    service.create({{"bin", {10, 10, 10}}, {"policy", std::string("hm\0-full", 8)}});
    ADD_FAILURE() << "accepted";
  } catch (const RequestError& e) {
    EXPECT_NE(std::string(e.what()).find("\"hm\\u0000-full\"; valid policies"), std::string::npos) << e.what();
  }
  try {
    service.describe(std::string("ab\0cd", 5));
    ADD_FAILURE() << "found";
  } catch (const RequestError& e) {
    EXPECT_EQ(std::string(e.what()), "no bin \"ab\\u0000cd\"");
  }
}

TEST(BinService, RequestsChooseModelsByNameAndNeverByPath) {
  ServiceConfig config;
  config.models = {{"bin10", kModelFile}};
  BinService service(config);
  const json d = service.describe(service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}})["id"]);
  EXPECT_EQ(d["model"], "bin10");  // the default (first) model, recorded by name: no path is shown
  EXPECT_EQ(service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"model", "bin10"}})["created"], true);
  for (const std::string& path : {kModelFile, std::string("/etc/passwd"), std::string("/proc/self/root/etc/passwd"),
                                  std::string(""), std::string("bin10\0", 6)}) {
    try {
      service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"model", path}});
      ADD_FAILURE() << "model " << path << " accepted";
    } catch (const RequestError& e) {
      EXPECT_EQ(e.status(), 400);
      EXPECT_NE(std::string(e.what()).find("unknown model"), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("models of this service: bin10"), std::string::npos) << e.what();
    }
  }
  // A service without models says so.
  BinService none(ServiceConfig{});
  EXPECT_EQ(status_of([&] { none.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}}); }), 400);
}

TEST(BinService, ModelsThatAreNotRegularFilesAreRefusedAtTheStart) {
  const fs::path dir = fresh_dir("fifo_model");
  const std::string fifo = (dir / "model.fifo").string();
  ASSERT_EQ(mkfifo(fifo.c_str(), 0600), 0);
  for (const std::string& path : {fifo, dir.string()}) {
    ServiceConfig config;
    config.models = {{"m", path}};
    try {
      BinService service(config);  // a FIFO would block in open() for ever
      ADD_FAILURE() << path << " accepted";
    } catch (const bpp::InputError& e) {
      EXPECT_NE(std::string(e.what()).find("not a regular file"), std::string::npos) << e.what();
    }
  }
  ServiceConfig twice;
  twice.models = {{"m", kModelFile}, {"m", kModelFile}};
  EXPECT_THROW(BinService service(twice), bpp::InputError);
  ServiceConfig bad_name;
  bad_name.models = {{"a b", kModelFile}};
  EXPECT_THROW(BinService service(bad_name), bpp::InputError);
}

TEST(BinService, PlannerSettingsWhoseProductExceedsTheBudgetAreRefused) {
  ServiceConfig config;
  config.models = {{"bin10", kModelFile}};
  config.max_decision_budget = 1000;
  BinService service(config);
  // Each in range alone; together 10 x 10 x 11 = 1100 rollouts a decision.
  try {
    service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"futures", 11}, {"top_actions", 10}, {"lookahead", 10}});
    ADD_FAILURE() << "accepted";
  } catch (const RequestError& e) {
    EXPECT_EQ(e.status(), 400);
    EXPECT_NE(std::string(e.what()).find("= 1100 per decision; this service allows at most 1000"), std::string::npos)
        << e.what();
  }
  EXPECT_EQ(status_of([&] {
              service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"lookahead", 10}, {"top_actions", 10},
                              {"expansions", 11}});
            }),
            400);
  // The lazy search (MCTS's default) counts its nodes: 10 x 101 = 1010 (each node one state) or
  // 2 x 60 x 3 group x 3 tree symmetries = 1080 is refused, 10 x 100 admitted.
  for (const json& lazy : {json{{"lookahead", 10}, {"lazy_nodes", 101}},
                           json{{"lookahead", 2}, {"lazy_nodes", 60}, {"lazy_group", 3}, {"tree_symmetries", 3}}}) {
    json create = {{"bin", {10, 10, 10}}, {"policy", "grevit"}};
    create.update(lazy);
    try {
      service.create(create);
      ADD_FAILURE() << "accepted " << lazy;
    } catch (const RequestError& e) {
      EXPECT_EQ(e.status(), 400);
      EXPECT_NE(std::string(e.what()).find("lazy_nodes"), std::string::npos) << e.what();
    }
  }
  EXPECT_EQ(status_of([&] {
              service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"lookahead", 10}, {"lazy_nodes", 100}});
            }),
            200);
  EXPECT_EQ(status_of([&] {
              service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"futures", 10}, {"top_actions", 10}, {"lookahead", 10}});
            }),
            200);
}

TEST(BinService, TheJournalLockIsTheFolderItselfSoRemovingItsFilesDoesNotFreeIt) {
  const fs::path dir = fresh_dir("lock_rm");
  ServiceConfig config;
  config.journal_dir = dir.string();
  BinService first(config);
  first.create({{"bin", {10, 10, 10}}, {"id", "a"}});
  for (const auto& e : fs::directory_iterator(dir)) fs::remove(e.path());  // rm DIR/*
  try {
    BinService second(config);
    ADD_FAILURE() << "a second service shares the journal folder";
  } catch (const bpp::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("in use by another grevit serve"), std::string::npos) << e.what();
  }
}

TEST(BinService, ADeleteThatCannotRemoveTheJournalIsAnErrorAndKeepsTheBin) {
  const fs::path dir = fresh_dir("unlink_fails");
  ServiceConfig config;
  config.journal_dir = dir.string();
  BinService service(config);
  service.create({{"bin", {10, 10, 10}}, {"id", "stuck"}});
  service.place("stuck", {{"block", {2, 2, 2}}});
  // unlink() of a non-empty folder fails even for root: the journal's name now is one.
  fs::rename(dir / "stuck.journal", dir / "moved");
  fs::create_directories(dir / "stuck.journal" / "x");
  try {
    service.remove("stuck");
    ADD_FAILURE() << "a DELETE whose unlink failed was answered as done";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("cannot remove the journal of bin \"stuck\""), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).find(dir.string()), std::string::npos) << "the message shows the folder: " << e.what();
  }
  EXPECT_EQ(service.describe("stuck")["placements"].size(), 1u);  // kept, still served
  // A create of the id is the same bin again, not a second create record in some file.
  EXPECT_FALSE(service.create({{"bin", {10, 10, 10}}, {"id", "stuck"}})["created"].get<bool>());
}

TEST(BinService, ACreateNeverAppendsToAJournalFileLeftBehind) {
  const fs::path dir = fresh_dir("leftover");
  ServiceConfig config;
  config.journal_dir = dir.string();
  BinService service(config);
  std::ofstream(dir / "old.journal") << "left by someone\n";
  try {
    service.create({{"bin", {10, 10, 10}}, {"id", "old"}});
    ADD_FAILURE() << "created on top of a leftover journal";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("old.journal"), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).find(dir.string()), std::string::npos) << "the message shows the folder: " << e.what();
  }
  std::ifstream in(dir / "old.journal");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_EQ(text, "left by someone\n");
  EXPECT_EQ(status_of([&] { service.describe("old"); }), 404);
}

TEST(BinService, ACreateWhileTheSameIdIsBeingDeletedNeverLosesTheNewBin) {
  const fs::path dir = fresh_dir("delete_race");
  ServiceConfig config;
  config.journal_dir = dir.string();
  config.models = {{"bin10", kModelFile}};
  std::atomic<int> create_status{0};
  {
    BinService service(config);
    // A decision of about a second (1,024 futures per candidate) holds the bin's mutex.
    service.create({{"bin", {10, 10, 10}}, {"id", "busy"}, {"policy", "grevit"}, {"futures", 1024}, {"top_actions", 32}});
    std::thread placing([&] { EXPECT_EQ(status_of([&] { service.place("busy", {{"block", {3, 3, 3}}}); }), 200); });
    std::this_thread::sleep_for(std::chrono::milliseconds(150));
    std::thread deleting([&] { service.remove("busy"); });  // waits for the decision
    std::this_thread::sleep_for(std::chrono::milliseconds(150));
    create_status = status_of([&] { service.create({{"bin", {10, 10, 10}}, {"id", "busy"}, {"policy", "hm-full"}}); });
    if (create_status == 200) {
      for (int i = 0; i < 3; ++i) service.place("busy", {{"block", {2, 2, 2}}, {"step", i}});
    }
    placing.join();
    deleting.join();
  }
  EXPECT_EQ(create_status, 409) << "a create during the DELETE was accepted";
  BinService restarted(config);
  // Whatever was answered, an acknowledged bin is never lost: here none was acknowledged.
  if (create_status == 200) {
    EXPECT_EQ(status_of([&] { restarted.describe("busy"); }), 200) << "the 201 create and its placements are gone";
  } else {
    EXPECT_EQ(status_of([&] { restarted.describe("busy"); }), 404);
  }
}

TEST(BinService, APlannerDecisionStopsAtTheWallClockCapOrWhenTheClientIsGone) {
  ServiceConfig config;
  config.models = {{"bin10", kModelFile}};
  config.decision_timeout_s = 0.3;
  config.max_decision_budget = 1L << 30;
  BinService service(config);
  // The client-gone half on a service whose cap is far away, so that on a loaded machine the cap
  // cannot come first and answer 503 (the cancellation is polled while the decision runs).
  config.decision_timeout_s = 120;
  BinService patient(config);
  // Minutes of rollouts (20,000 futures x 32 candidates) or of tree search (8 blocks deep).
  for (const json& heavy : {json{{"futures", 20000}, {"top_actions", 32}},
                            json{{"lookahead", 8}, {"top_actions", 32}, {"expansions", 100000}}}) {
    json create = {{"bin", {10, 10, 10}}, {"policy", "grevit"}};
    create.update(heavy);
    const std::string id = service.create(create)["id"], patient_id = patient.create(create)["id"];
    const json before = service.describe(id), patient_before = patient.describe(patient_id);
    const json preview = json::array({{2, 2, 2}, {1, 2, 3}, {3, 1, 2}, {2, 2, 1}, {1, 1, 2}, {2, 3, 2}, {1, 2, 2}});
    auto t0 = std::chrono::steady_clock::now();
    EXPECT_EQ(status_of([&] { service.place(id, {{"block", {3, 3, 3}}, {"preview", preview}}); }), 503) << heavy;
    EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 5.0) << heavy;
    t0 = std::chrono::steady_clock::now();
    EXPECT_EQ(status_of([&] {
                patient.place(patient_id, {{"block", {3, 3, 3}}, {"preview", preview}}, [] { return true; });
              }),
              408) << heavy;
    EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 5.0) << heavy;
    EXPECT_EQ(service.describe(id), before) << "a stopped decision changed the bin";
    EXPECT_EQ(patient.describe(patient_id), patient_before) << "a stopped decision changed the bin";
  }
}

// A bin's stability rule and its blocks' densities reach the environment, survive a restart on the
// journal, and a model of another rule needs "any_stability".
TEST(BinService, StabilityRulesAndDensitiesAreAppliedAndJournalled) {
  const fs::path dir = fresh_dir("stability");
  ServiceConfig config;
  config.journal_dir = dir.string();
  config.models = {{"bin10", kModelFile}};
  const json bin = {{"bin", {4, 5, 10}}, {"policy", "dbl-full"}, {"orientations", 2}};
  json pct_request = bin, zhao_request = bin;
  pct_request["stability"] = "pct";
  BinService twin(ServiceConfig{});  // the same bin, never restarted
  const std::string twin_id = twin.create(pct_request)["id"];
  std::string pct, zhao;
  json before;
  // A plank [2, 5, 1] on the floor, then [3, 5, 1], which fits only over it, overhanging one cell:
  // PCT's rule holds it (its centre 1.5 inside the contact shrunk to [0.1, 1.9]); Zhao's refuses it
  // (10 of 15 cells supported, two corners), so that bin closes.
  const std::vector<json> blocks = {{2, 5, 1, 0.5}, {3, 5, 1, 0.25}, {1, 5, 1}, {1, 5, 2, 0.75}, {2, 2, 2}};
  {
    BinService service(config);
    pct = service.create(pct_request)["id"];
    zhao = service.create(zhao_request)["id"];
    for (const std::string& id : {pct, zhao}) service.place(id, {{"block", blocks[0]}});
    const json over = service.place(pct, {{"block", blocks[1]}});
    EXPECT_EQ(over["z"], 1) << over;
    EXPECT_EQ(over["block"], blocks[1]);  // the density is echoed
    EXPECT_EQ(service.place(zhao, {{"block", blocks[1]}})["placed"], false);
    before = service.describe(pct);
    EXPECT_EQ(status_of([&] { service.create({{"bin", {10, 10, 10}}, {"stability", "wobbly"}}); }), 400);
    EXPECT_EQ(status_of([&] { service.place(pct, {{"block", {1, 1, 1, -1}}}); }), 400);
    EXPECT_EQ(status_of([&] { service.place(pct, {{"block", {1, 1, 1, "heavy"}}}); }), 400);
    // The shipped model was trained under zhao.
    EXPECT_EQ(status_of([&] { service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"stability", "none"}}); }), 400);
    EXPECT_EQ(service.create({{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"stability", "none"}, {"any_stability", true}})["created"],
              true);
  }
  for (size_t k = 0; k < 2; ++k) twin.place(twin_id, {{"block", blocks[k]}});
  BinService restored(config);
  EXPECT_EQ(restored.describe(pct), before);
  // The restored bin knows its boxes and their loads: it decides as the bin that never restarted.
  for (size_t k = 2; k < blocks.size(); ++k) {
    const json a = restored.place(pct, {{"block", blocks[k]}}), b = twin.place(twin_id, {{"block", blocks[k]}});
    EXPECT_EQ(a, b) << k;
  }
}

namespace {

// The status and message of the RequestError a request throws (0 and "" when none).
std::pair<int, std::string> refusal_of(const std::function<void()>& request) {
  try {
    request();
  } catch (const RequestError& e) {
    return {e.status(), e.what()};
  }
  return {0, ""};
}

// A box of `b`'s cells in millimetres at 25 mm per cell, each side a little short of whole cells
// (b * 25 - 3.5 mm): rounded up, it is b again.
json short_mm(const bpp::Block& b) { return json::array({b.x * 25 - 3.5, b.y * 25 - 3.5, b.z * 25 - 3.5}); }

}  // namespace

TEST(BinService, MillimetreBinsPlayTheirCellsAndAnswerInMillimetres) {
  BinService service(ServiceConfig{});
  // 260 x 250 x 251 mm at 25 mm: floor gives 10 x 10 x 10 cells, inside the real bin.
  const json request = {{"bin", {260, 250, 251}}, {"resolution_mm", 25}, {"policy", "hm-full"}};
  for (size_t s = 0; s < 10; ++s) {
    const auto& seq = cut2()[s];
    const std::string id = service.create(request)["id"];
    double volume_mm = 0;
    for (size_t i = 0; i < seq.size(); ++i) {
      const json a = service.place(id, {{"block", short_mm(seq[i])}, {"step", i}});
      if (!a["placed"].get<bool>()) break;
      volume_mm += (seq[i].x * 25 - 3.5) * (seq[i].y * 25 - 3.5) * (seq[i].z * 25 - 3.5);
      EXPECT_EQ(a["block"], short_mm(seq[i]));
    }
    auto policy = bpp::make_heuristic("hm-full");
    const auto expected = bpp::run_episode(*policy, bpp::Bin{10, 10, 10}, seq);
    const json d = service.describe(id);
    ASSERT_EQ(d["placements"].size(), expected.placements.size());
    for (size_t k = 0; k < expected.placements.size(); ++k) {
      const json& p = d["placements"][k];
      const bpp::Placement& e = expected.placements[k];
      EXPECT_EQ(p["x"].get<double>(), e.x * 25.0);
      EXPECT_EQ(p["y"].get<double>(), e.y * 25.0);
      EXPECT_EQ(p["z"].get<double>(), e.z * 25.0);
      EXPECT_EQ(p["extents"], json::array({e.dx * 25.0, e.dy * 25.0, e.dz * 25.0}));
      EXPECT_EQ(p["cells"]["x"], e.x);
      EXPECT_EQ(p["cells"]["extents"], json::array({e.dx, e.dy, e.dz}));
    }
    EXPECT_DOUBLE_EQ(d["ratio"].get<double>(), expected.ratio);
    EXPECT_DOUBLE_EQ(d["ratio_mm"].get<double>(), volume_mm / (260.0 * 250 * 251));
    EXPECT_EQ(d["bin_cells"], json::array({10, 10, 10}));
    EXPECT_EQ(d["resolution_mm"], 25.0);
  }
  // Rounded up, never down: 25 mm is one cell, 25.5 mm two; 300 mm at 0.1 mm is 3000 cells
  // (300 / 0.1 is 2999.9999999999995 in doubles), so the whole 300 mm bin side is 3 cells at 100.
  const std::string id = service.create({{"bin", {100, 100, 250}}, {"resolution_mm", 25}, {"policy", "cp"}})["id"];
  EXPECT_EQ(service.place(id, {{"block", {25, 25.5, 100}}})["cells"]["extents"], json::array({1, 2, 4}));
  EXPECT_EQ(service.describe(service.create({{"bin", {0.3, 0.3, 0.3}}, {"resolution_mm", 0.1}})["id"])["bin_cells"],
            json::array({3, 3, 3}));
  // A retry is compared in millimetres: another size of the same cells is another box.
  EXPECT_EQ(service.place(id, {{"block", {25, 25.5, 100}}, {"step", 0}})["x"], 0.0);
  EXPECT_EQ(refusal_of([&] { service.place(id, {{"block", {24, 25.5, 100}}, {"step", 0}}); }).first, 409);
}

TEST(BinService, MillimetreSizesAndResolutionsOutsideTheLimitsAreRefusedNamingTheField) {
  BinService service(ServiceConfig{});
  struct Case {
    json request;
    std::vector<std::string> said;
  };
  const std::vector<Case> creates{
      {{{"bin", {2600, 800, 1500}}, {"resolution_mm", 25}}, {"'bin[0]' 2600 mm", "104 cells", "kMaxBinSide", "at least 26 mm per cell"}},
      {{{"bin", {1200, 2525, 1500}}, {"resolution_mm", 25}}, {"'bin[1]' 2525 mm", "101 cells", "kMaxBinSide"}},
      {{{"bin", {1200, 800, 6400}}, {"resolution_mm", 25}}, {"'bin[2]'", "256 cells", "kMaxBinHeight"}},
      {{{"bin", {1200, 800, 1500}}, {"resolution_mm", 1}}, {"'bin[0]'", "1200 cells", "kMaxBinSide"}},
      {{{"bin", {20, 800, 1500}}, {"resolution_mm", 25}}, {"'bin[0]' 20 mm holds no whole cell"}},
      {{{"bin", {-5, 800, 1500}}, {"resolution_mm", 25}}, {"'bin[0]' -5", "positive number of millimetres"}},
      {{{"bin", {1200, 0, 1500}}, {"resolution_mm", 25}}, {"'bin[1]' 0", "positive number"}},
      {{{"bin", {1200, "800", 1500}}, {"resolution_mm", 25}}, {"\"bin[1]\" must be a positive number"}},
      {{{"bin", {1200, 800}}, {"resolution_mm", 25}}, {"\"bin\" must be an array of three numbers"}},
      {{{"bin", {1200, 800, 1500}}, {"resolution_mm", 0}}, {"'resolution_mm' 0", "positive number of millimetres per cell"}},
      {{{"bin", {1200, 800, 1500}}, {"resolution_mm", -2.5}}, {"'resolution_mm' -2.5"}},
      {{{"bin", {1200, 800, 1500}}, {"resolution_mm", "25"}}, {"\"resolution_mm\" must be a positive number"}},
  };
  for (const auto& c : creates) {
    const auto [status, message] = refusal_of([&] { service.create(c.request); });
    EXPECT_EQ(status, 400) << c.request;
    for (const auto& s : c.said) EXPECT_NE(message.find(s), std::string::npos) << c.request << " -> " << message;
  }
  // 2524.9 mm is 100.996 cells: floor 100, at the limit, accepted.
  EXPECT_EQ(service.describe(service.create({{"bin", {1200, 2524.9, 1500}}, {"resolution_mm", 25}})["id"])["bin_cells"],
            json::array({48, 100, 60}));
  // 1200 x 800 x 1500 mm at 25 mm: 48 x 32 x 60 cells.
  const std::string id = service.create({{"bin", {1200, 800, 1500}}, {"resolution_mm", 25}, {"orientations", 2}})["id"];
  EXPECT_EQ(service.describe(id)["bin_cells"], json::array({48, 32, 60}));
  const std::vector<Case> places{
      {{{"block", {0, 100, 100}}}, {"'block[0]' 0", "positive number of millimetres"}},
      {{{"block", {100, -1, 100}}}, {"'block[1]' -1"}},
      {{{"block", {100, 100, "tall"}}}, {"\"block[2]\" must be a positive number"}},
      {{{"block", {100, 100, 100, -1}}}, {"density"}},
      {{{"block", {100, 100, 100}}, {"preview", {{100, 100, 0}}}}, {"'preview[0][2]' 0"}},
  };
  for (const auto& c : places) {
    const auto [status, message] = refusal_of([&] { service.place(id, c.request); });
    EXPECT_EQ(status, 400) << c.request;
    for (const auto& s : c.said) EXPECT_NE(message.find(s), std::string::npos) << c.request << " -> " << message;
  }
  // Larger than the bin (1201 mm is 49 cells; two orientations keep the height): 422 naming it.
  for (const json& big : {json::array({1201, 100, 100}), json::array({100, 100, 1501})}) {
    const auto [status, message] = refusal_of([&] { service.place(id, {{"block", big}}); });
    EXPECT_EQ(status, 422) << big;
    EXPECT_NE(message.find("\"block\""), std::string::npos) << message;
    EXPECT_NE(message.find("fits the empty bin 1200x800x1500 mm (48x32x60 cells)"), std::string::npos) << message;
  }
  // 1200 mm exactly still fits (48 cells), and nothing was placed by the refusals.
  EXPECT_EQ(service.describe(id)["steps"], 0);
  EXPECT_EQ(service.place(id, {{"block", {1200, 800, 100}}})["placed"], true);
}

TEST(BinService, AMillimetreBinIsJournalledAsGivenAndRestoredExactly) {
  const fs::path dir = fresh_dir("millimetres");
  ServiceConfig config;
  config.journal_dir = dir.string();
  const json request = {{"bin", {260.5, 250, 251}}, {"resolution_mm", 25}, {"policy", "ep"}};
  const auto& seq = cut2()[3];
  std::string id;
  json before;
  {
    BinService service(config);
    id = service.create(request)["id"];
    for (size_t i = 0; i < 6; ++i) service.place(id, {{"block", short_mm(seq[i])}, {"step", i}});
    before = service.describe(id);
  }
  // The journal holds the millimetres as given, not the cells.
  std::ifstream in(dir / (id + ".journal"));
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_NE(text.find("\"resolution_mm\":25.0"), std::string::npos) << text;
  EXPECT_NE(text.find("260.5"), std::string::npos) << text;
  EXPECT_NE(text.find(short_mm(seq[0]).dump()), std::string::npos) << text;
  BinService restored(config);
  EXPECT_EQ(restored.describe(id), before);
  // A retry of a journalled step gets the recorded answer.
  const json retried = restored.place(id, {{"block", short_mm(seq[5])}, {"step", 5}});
  EXPECT_EQ(retried["x"], before["placements"][5]["x"]);
  EXPECT_EQ(retried["action"], before["placements"][5]["action"]);
  // It goes on as a bin that never restarted (EP keeps its points between decisions).
  for (size_t i = 6; i < seq.size(); ++i)
    if (!restored.place(id, {{"block", short_mm(seq[i])}, {"step", i}})["placed"].get<bool>()) break;
  auto policy = bpp::make_heuristic("ep");
  const auto expected = bpp::run_episode(*policy, bpp::Bin{10, 10, 10}, seq).placements;
  const json played = restored.describe(id)["placements"];
  ASSERT_EQ(played.size(), expected.size());
  for (size_t k = 0; k < expected.size(); ++k) {
    EXPECT_EQ(played[k]["action"], expected[k].action) << k;
    EXPECT_EQ(played[k]["z"].get<double>(), expected[k].z * 25.0) << k;
  }
}
