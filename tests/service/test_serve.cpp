// grevit serve over HTTP on loopback: the placements equal grevit eval's, a bounded load test, a
// SIGKILL-and-restart test on the journal, and bad requests (each a 4xx, the service live after).
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include <algorithm>
#include <atomic>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <random>
#include <sstream>

#include "bpp/agent/agent.h"
#include "bpp/heuristics.h"
#include "bpp/sequences.h"
#include "serve_process.h"

namespace fs = std::filesystem;
namespace bpp = grevit::bpp;
using grevit_test::JsonClient;
using grevit_test::Reply;
using grevit_test::ServeProcess;
using nlohmann::json;

namespace {

const std::string kSource = GREVIT_SOURCE_DIR;
const std::string kModel = kSource + "/models/grevit-bin10.safetensors";
const std::string kModelFlag = "bin10=" + kModel;  // grevit serve --model NAME=FILE

fs::path scratch(const std::string& name) {
  const fs::path d = fs::path(GREVIT_BINARY_DIR) / ("test_serve_" + std::to_string(getpid())) / name;
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

std::string read_file(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

const bpp::SequenceSet& shipped(const std::string& data) {
  static std::map<std::string, bpp::SequenceSet> sets;
  static std::mutex mutex;
  std::lock_guard lock(mutex);
  auto& s = sets[data];
  if (s.empty()) s = bpp::read_sequences_file(kSource + "/data/" + data + "_10x10x10.csv", bpp::Bin{10, 10, 10});
  return s;
}

json block_json(const bpp::Block& b) { return json::array({b.x, b.y, b.z}); }

// `grevit eval --placements` for the first `count` sequences of a shipped set.
std::string eval_placements(const std::string& data, const std::string& policy_flags, int count) {
  const fs::path out = scratch("eval") / "placements.csv";
  const std::string cmd = grevit_test::kGrevitBinary + " eval " + policy_flags + " --sequences " + kSource + "/data/" +
                          data + "_10x10x10.csv --bin 10,10,10 --count " + std::to_string(count) +
                          " --placements " + out.string() + " > /dev/null";
  EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
  return read_file(out);
}

// The same sequences played through the service, one request per block (with the next
// `lookahead - 1` blocks as the preview), written in eval's placements format.
std::string served_placements(int port, const json& create, const std::string& data, int count, int lookahead) {
  JsonClient client(port);
  std::ostringstream csv;
  csv << "sequence,step,x,y,z,dx,dy,dz\n";
  const auto& set = shipped(data);
  for (int s = 0; s < count; ++s) {
    const Reply made = client.post("/bins", create);
    EXPECT_EQ(made.status, 201) << made.raw;
    const std::string id = made.body.value("id", "");
    const auto& seq = set[static_cast<size_t>(s)];
    for (size_t i = 0; i < seq.size(); ++i) {
      json preview = json::array();
      for (size_t k = i + 1; k < seq.size() && k < i + static_cast<size_t>(lookahead); ++k) preview.push_back(block_json(seq[k]));
      const Reply r = client.post("/bins/" + id + "/place", json{{"block", block_json(seq[i])}, {"preview", preview}});
      EXPECT_EQ(r.status, 200) << r.raw;
      if (r.status != 200 || !r.body["placed"].get<bool>()) break;
      const auto& e = r.body["extents"];
      csv << s << ',' << i << ',' << r.body["x"] << ',' << r.body["y"] << ',' << r.body["z"] << ',' << e[0] << ','
          << e[1] << ',' << e[2] << '\n';
    }
    EXPECT_EQ(client.del("/bins/" + id).status, 200);
  }
  return csv.str();
}

#define REQUIRE_SERVE() \
  if (!fs::exists(grevit_test::kGrevitBinary)) GTEST_SKIP() << grevit_test::kGrevitBinary << " not built"

}  // namespace

TEST(Serve, PlacementsEqualGrevitEvalByteForByte) {
  REQUIRE_SERVE();
  ServeProcess server(0, {"--model", kModelFlag});
  // A whole shipped set with the strongest heuristic, and one stateful heuristic.
  EXPECT_EQ(served_placements(server.port(), {{"bin", {10, 10, 10}}, {"policy", "hm-full"}}, "cut2", 500, 1),
            eval_placements("cut2", "--policy hm-full", 500));
  EXPECT_EQ(served_placements(server.port(), {{"bin", {10, 10, 10}}, {"policy", "ems"}}, "random", 100, 1),
            eval_placements("random", "--policy ems", 100));
  // The learned policy: greedy, then both planners with three blocks previewed.
  EXPECT_EQ(served_placements(server.port(), {{"bin", {10, 10, 10}}, {"policy", "grevit"}}, "cut2", 20, 1),
            eval_placements("cut2", "--policy grevit --model " + kModel, 20));
  EXPECT_EQ(served_placements(server.port(),
                              {{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"futures", 4}, {"lookahead", 3}, {"top_actions", 8}},
                              "cut1", 3, 3),
            eval_placements("cut1", "--policy grevit --model " + kModel + " --futures 4 --lookahead 3 --top-actions 8", 3));
  EXPECT_EQ(served_placements(server.port(),
                              {{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"lookahead", 3}, {"expansions", 8}},
                              "cut2", 3, 3),
            eval_placements("cut2", "--policy grevit --model " + kModel + " --lookahead 3 --expansions 8", 3));
}

TEST(Serve, ParallelClientsOfTheLearnedPolicyPlaceAsGrevitEval) {
  REQUIRE_SERVE();
  // Four clients drive greedy GREViT bins at once (the critic's forward passes run concurrently
  // in the service's worker threads on one shared model); each bin must still place as eval.
  ServeProcess server(0, {"--model", kModelFlag});
  constexpr int kClients = 4, kPerClient = 3;
  std::vector<std::string> csv(kClients * kPerClient);
  std::vector<std::thread> clients;
  for (int c = 0; c < kClients; ++c) {
    clients.emplace_back([&, c] {
      JsonClient client(server.port());
      for (int k = 0; k < kPerClient; ++k) {
        const int s = c * kPerClient + k;
        const std::string id = client.post("/bins", json{{"bin", {10, 10, 10}}, {"policy", "grevit"}}).body.value("id", "");
        const auto& seq = shipped("cut2")[static_cast<size_t>(s)];
        std::ostringstream out;
        for (size_t i = 0; i < seq.size(); ++i) {
          const Reply r = client.post("/bins/" + id + "/place", json{{"block", block_json(seq[i])}});
          if (r.status != 200 || !r.body["placed"].get<bool>()) break;
          const auto& e = r.body["extents"];
          out << s << ',' << i << ',' << r.body["x"] << ',' << r.body["y"] << ',' << r.body["z"] << ',' << e[0] << ','
              << e[1] << ',' << e[2] << '\n';
        }
        csv[static_cast<size_t>(s)] = out.str();
      }
    });
  }
  for (auto& t : clients) t.join();
  std::string served = "sequence,step,x,y,z,dx,dy,dz\n";
  for (const auto& part : csv) served += part;
  EXPECT_EQ(served, eval_placements("cut2", "--policy grevit --model " + kModel, kClients * kPerClient));
}

TEST(Serve, LoadTestSixteenClientsFiveHundredPlacementsEach) {
  REQUIRE_SERVE();
  const fs::path journal = scratch("load_journal");
  ServeProcess server(0, {"--journal", journal.string()});
  constexpr int kClients = 16, kPlacements = 500;
  std::vector<std::vector<double>> latencies(kClients);
  std::atomic<int> errors{0}, bins{0};
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<std::thread> clients;
  for (int c = 0; c < kClients; ++c) {
    clients.emplace_back([&, c] {
      JsonClient client(server.port());
      const auto& set = shipped("cut2");
      size_t seq = static_cast<size_t>(c);
      std::string id;
      size_t step = 0;
      for (int n = 0; n < kPlacements; ++n) {
        if (id.empty()) {
          const Reply made = client.post("/bins", json{{"bin", {10, 10, 10}}, {"policy", "hm-full"}});
          if (made.status != 201) {
            ++errors;
            ADD_FAILURE() << "client " << c << " after " << n << " placements: create answered " << made.status << " " << made.raw;
            return;
          }
          id = made.body["id"];
          ++bins;
          step = 0;
        }
        const auto& blocks = set[seq % set.size()];
        const auto s = std::chrono::steady_clock::now();
        const Reply r = client.post("/bins/" + id + "/place", json{{"block", block_json(blocks[step])}, {"step", step}});
        latencies[static_cast<size_t>(c)].push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - s).count());
        if (r.status != 200) {
          ++errors;
          ADD_FAILURE() << "client " << c << ": place answered " << r.status << " " << r.raw;
          return;
        }
        if (!r.body["placed"].get<bool>() || ++step == blocks.size()) {
          id.clear();  // closed or sequence done: the next placement opens a new bin
          seq += kClients;
        }
      }
    });
  }
  for (auto& t : clients) t.join();
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(errors.load(), 0);
  std::vector<double> all;
  for (const auto& l : latencies) all.insert(all.end(), l.begin(), l.end());
  ASSERT_EQ(all.size(), static_cast<size_t>(kClients * kPlacements));
  std::sort(all.begin(), all.end());
  const auto pct = [&](double p) { return all[std::min(all.size() - 1, static_cast<size_t>(p * static_cast<double>(all.size())))]; };
  std::printf("load test: %d clients x %d placements (hm-full, journal synced per decision) in %.2f s: %.0f placements/s, "
              "p50 %.2f ms, p99 %.2f ms, %d bins\n",
              kClients, kPlacements, seconds, static_cast<double>(all.size()) / seconds, pct(0.50), pct(0.99), bins.load());
  EXPECT_EQ(JsonClient(server.port()).get("/health").status, 200);
}

TEST(Serve, SigkillAndRestartLosesAndDuplicatesNothing) {
  REQUIRE_SERVE();
  const fs::path journal = scratch("kill_journal");
  auto server = std::make_unique<ServeProcess>(0, std::vector<std::string>{"--journal", journal.string(), "--model", kModelFlag});
  const int port = server->port();
  // 24 bins on CUT-2 sequences, with heuristics that keep state between decisions among them.
  // The learned policy among them: its bins are restored with the model the journal names.
  const std::vector<std::string> policies = {"hm-full", "ep", "ems", "dbl-full", "grevit", "hm-full"};
  constexpr int kBins = 24, kClients = 4, kKills = 5;
  std::atomic<int> retries{0}, finished{0};
  std::vector<std::string> ids(kBins);
  std::vector<std::thread> clients;
  for (int c = 0; c < kClients; ++c) {
    clients.emplace_back([&, c] {
      JsonClient client(port);
      // A request is repeated, unchanged, until it is answered: "id" and "step" make repeats safe.
      auto until_answered = [&](const std::string& path, const json& body) {
        while (true) {
          const Reply r = client.post(path, body);
          if (r.status >= 0) return r;
          ++retries;
          std::this_thread::sleep_for(std::chrono::milliseconds(20));
        }
      };
      for (int b = c; b < kBins; b += kClients) {
        const std::string id = "kill-" + std::to_string(b);
        json create = {{"id", id}, {"bin", {10, 10, 10}}, {"policy", policies[b % policies.size()]}};
        if (create["policy"] == "grevit") create["model"] = "bin10";
        const Reply made = until_answered("/bins", create);
        EXPECT_TRUE(made.status == 201 || made.status == 200) << made.raw;
        ids[static_cast<size_t>(b)] = id;
        const auto& seq = shipped("cut2")[static_cast<size_t>(b)];
        for (size_t i = 0; i < seq.size(); ++i) {
          const Reply r = until_answered("/bins/" + id + "/place", {{"block", block_json(seq[i])}, {"step", i}});
          ASSERT_EQ(r.status, 200) << r.raw;
          if (!r.body["placed"].get<bool>()) break;
          std::this_thread::sleep_for(std::chrono::milliseconds(20));  // >= 2.2 s per client: every kill falls mid-run
        }
      }
      ++finished;
    });
  }
  std::mt19937 rng(12345);
  int kills = 0;
  std::vector<std::string> restarts;
  while (finished.load() < kClients && kills < kKills) {
    std::this_thread::sleep_for(std::chrono::milliseconds(std::uniform_int_distribution<int>(50, 250)(rng)));
    if (finished.load() == kClients) break;
    server->kill_now();
    ++kills;
    server = std::make_unique<ServeProcess>(port, std::vector<std::string>{"--journal", journal.string(), "--model", kModelFlag});
    restarts.push_back(server->first_line());
  }
  for (auto& t : clients) t.join();
  EXPECT_EQ(kills, kKills) << "the run ended before every kill; make the clients slower";
  for (const auto& r : restarts) std::printf("restart: %s", r.c_str());
  std::printf("%d kills, %d request attempts refused or cut (then repeated)\n", kills, retries.load());
  // Every bin holds exactly the placements of an uninterrupted run of its policy.
  JsonClient client(port);
  for (int b = 0; b < kBins; ++b) {
    const Reply d = client.get("/bins/" + ids[static_cast<size_t>(b)]);
    ASSERT_EQ(d.status, 200) << d.raw;
    const std::string& name = policies[b % policies.size()];
    std::unique_ptr<bpp::PlacementPolicy> policy;
    if (name == "grevit") policy = std::make_unique<bpp::agent::GREViTPolicy>(bpp::agent::load_model(kModel));
    else policy = bpp::make_heuristic(name);
    const auto expected = bpp::run_episode(*policy, bpp::Bin{10, 10, 10}, shipped("cut2")[static_cast<size_t>(b)]);
    std::vector<bpp::Placement> got;
    for (const auto& p : d.body["placements"]) {
      const auto& e = p["extents"];
      got.push_back({p["x"], p["y"], p["z"], e[0], e[1], e[2], p["orientation"], p["action"]});
    }
    EXPECT_EQ(got, expected.placements) << "bin " << b << " (" << policies[b % policies.size()] << ")";
    EXPECT_DOUBLE_EQ(d.body["ratio"].get<double>(), expected.ratio);
  }
  EXPECT_EQ(client.get("/bins").body["bins"].size(), static_cast<size_t>(kBins));
}

namespace {

// Sends raw bytes on a fresh TCP connection; returns what came back (maybe nothing).
std::string raw_exchange(int port, const std::string& bytes) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  timeval tv{2, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  std::string got;
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0) {
    (void)!send(fd, bytes.data(), bytes.size(), MSG_NOSIGNAL);
    shutdown(fd, SHUT_WR);
    char buf[4096];
    ssize_t n;
    while ((n = recv(fd, buf, sizeof buf, 0)) > 0) got.append(buf, static_cast<size_t>(n));
  }
  close(fd);
  return got;
}

}  // namespace

TEST(Serve, EveryBadRequestGetsA4xxJsonErrorAndTheServiceKeepsServing) {
  REQUIRE_SERVE();
  ServeProcess server(0, {"--model", kModelFlag});
  JsonClient client(server.port());
  const std::string bin = client.post("/bins", json{{"bin", {10, 10, 10}}}).body["id"];
  const std::string place = "/bins/" + bin + "/place";
  // A bin that is then closed: a 2x2x2 block fills it, the next block fits nowhere.
  const std::string tiny = client.post("/bins", json{{"bin", {2, 2, 2}}}).body["id"];
  ASSERT_TRUE(client.post("/bins/" + tiny + "/place", json{{"block", {2, 2, 2}}}).body["placed"].get<bool>());
  const Reply closing = client.post("/bins/" + tiny + "/place", json{{"block", {1, 1, 1}}});
  EXPECT_EQ(closing.status, 200);
  EXPECT_EQ(closing.body, (json{{"placed", false}, {"closed", true}, {"step", 1}, {"ratio", 1.0}}));

  json sixty_five = json::array();
  for (int i = 0; i < 65; ++i) sixty_five.push_back({2, 2, 2});
  const std::string sixty_five_blocks = sixty_five.dump();
  struct Case {
    std::string method, path, body;
    int status;
    std::string says;  // a piece of the error message
  };
  const std::vector<Case> cases = {
      {"POST", "/bins", "{", 400, "malformed JSON"},
      {"POST", "/bins", "", 400, "malformed JSON"},
      {"POST", "/bins", "[10,10,10]", 400, "JSON object"},
      {"POST", "/bins", "null", 400, "JSON object"},
      {"POST", "/bins", "{}", 400, "missing field \"bin\""},
      {"POST", "/bins", R"({"bin":"10,10,10"})", 400, "array of three integers"},
      {"POST", "/bins", R"({"bin":[10,10]})", 400, "array of three integers"},
      {"POST", "/bins", R"({"bin":[0,10,10]})", 400, "out of range"},
      {"POST", "/bins", R"({"bin":[10,101,10]})", 400, "out of range"},
      {"POST", "/bins", R"({"bin":[10,1.5,10]})", 400, "must be an integer"},
      {"POST", "/bins", R"({"bin":[10,10,10],"orientations":3})", 400, "expected 6 or 2"},
      {"POST", "/bins", R"({"bin":[10,10,10],"orientations":"6"})", 400, "must be an integer"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":7})", 400, "must be a string"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":"best"})", 400, "unknown policy"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":"hm","futures":32})", 400, "takes none"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":"grevit","model":"/no/such.safetensors"})", 400, "unknown model"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":"grevit","model":")" + kModel + R"("})", 400, "unknown model"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":"grevit","model":""})", 400, "unknown model \"\"; models of this service: bin10"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":"grevit","model":"bin10","futures":"many"})", 400, "must be a number"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":"grevit","model":"bin10","lookahead":0})", 400, "--lookahead"},
      {"POST", "/bins", R"({"bin":[12,12,12],"policy":"grevit","model":"bin10"})", 400, "larger than the training bin"},
      {"POST", "/bins", R"({"bin":[10,10,10],"policy":"grevit","futures":100000,"top_actions":6144,"lookahead":64})", 400,
       "per decision; this service allows at most"},
      {"POST", "/bins", R"({"bin":[1e400,1,1]})", 400, "number overflow"},
      {"POST", "/bins", R"({"bin":[10,10,10],"bin":[2,2,2]})", 400, "\"bin\" appears twice"},
      {"POST", "/bins", R"({"bin":[10,10,10],"a\u0000b":1})", 400, "unknown field \"a\\u0000b\"; valid fields"},
      {"POST", "/bins", R"({"bin":[10,10,10],"colour":"red"})", 400, "unknown field \"colour\""},
      {"POST", "/bins", R"({"bin":[10,10,10],"id":"no spaces"})", 400, "\"id\""},
      {"POST", "/bins", R"({"bin":[10,10,11],"id":")" + tiny + R"("})", 409, "other settings"},
      {"POST", "/bins/nope/place", R"({"block":[2,2,2]})", 404, "no bin \"nope\""},
      {"POST", place, "{\"block\":", 400, "malformed JSON"},
      {"POST", place, "{}", 400, "missing field \"block\""},
      {"POST", place, R"({"block":"2x2x2"})", 400, "must be a block [a, b, c] or [a, b, c, density]"},
      {"POST", place, R"({"block":[2,2]})", 400, "must be a block [a, b, c] or [a, b, c, density]"},
      {"POST", place, R"({"block":[0,2,2]})", 400, "out of range"},
      {"POST", place, R"({"block":[2,2,-1]})", 400, "out of range"},
      {"POST", place, R"({"block":[2,2,true]})", 400, "must be an integer"},
      {"POST", place, R"({"block":[11,3,3]})", 422, "fits the empty 10x10x10 bin in none"},
      {"POST", place, R"({"block":[2,2,2],"preview":5})", 400, "\"preview\" must be an array"},
      {"POST", place, R"({"block":[2,2,2],"preview":[[2,2,2],[2,2]]})", 400, "preview[1]"},
      {"POST", place, R"({"block":[2,2,2],"preview":)" + sixty_five_blocks + "}", 400, "at most 64"},
      {"POST", place, R"({"block":[2,2,2],"step":-1})", 400, "out of range"},
      {"POST", place, R"({"block":[2,2,2],"step":"0"})", 400, "must be an integer"},
      {"POST", place, R"({"block":[2,2,2],"step":5})", 409, "ahead"},
      {"POST", place, R"({"block":[2,2,2],"speed":1})", 400, "unknown field \"speed\""},
      {"POST", "/bins/" + tiny + "/place", R"({"block":[1,1,1]})", 409, "closed"},
      {"POST", "/bins", std::string(70000, ' '), 413, "larger than 65536 bytes"},
      {"GET", "/bins/nope", "", 404, "no bin"},
      {"DELETE", "/bins/nope", "", 404, "no bin"},
      {"GET", "/nothing/here", "", 404, "no endpoint GET \"/nothing/here\""},
      {"PUT", "/bins", "{}", 404, "no endpoint PUT \"/bins\""},
  };
  for (const auto& c : cases) {
    httplib::Result r = c.method == "POST"     ? client.raw().Post(c.path, c.body, "application/json")
                        : c.method == "GET"    ? client.raw().Get(c.path)
                        : c.method == "DELETE" ? client.raw().Delete(c.path)
                                               : client.raw().Put(c.path, c.body, "application/json");
    ASSERT_TRUE(r) << c.method << " " << c.path << ": no answer";
    EXPECT_EQ(r->status, c.status) << c.method << " " << c.path << " " << c.body.substr(0, 200) << " -> " << r->body;
    const json body = json::parse(r->body, nullptr, false);
    ASSERT_TRUE(body.is_object() && body.contains("error")) << r->body;
    EXPECT_NE(body["error"].get<std::string>().find(c.says), std::string::npos)
        << c.method << " " << c.path << ": expected the error to say '" << c.says << "', got " << r->body;
  }
  // Random byte strings: as request bodies of every POST endpoint, and as whole raw requests.
  std::mt19937 rng(7);
  auto random_bytes = [&](size_t max_len) {
    std::string s(std::uniform_int_distribution<size_t>(0, max_len)(rng), '\0');
    for (auto& ch : s) ch = static_cast<char>(std::uniform_int_distribution<int>(0, 255)(rng));
    return s;
  };
  for (int i = 0; i < 200; ++i) {
    const std::string path = i % 2 ? "/bins" : place;
    const Reply r = client.post(path, random_bytes(2000));
    EXPECT_GE(r.status, 400) << path;
    EXPECT_LT(r.status, 500) << path << ": " << r.raw;
    EXPECT_TRUE(r.body.is_object() && r.body.contains("error")) << r.raw;
  }
  for (int i = 0; i < 50; ++i) {
    const std::string got = raw_exchange(server.port(), random_bytes(3000));
    // httplib answers a request it cannot parse with 400, or closes the connection.
    if (!got.empty()) {
      EXPECT_EQ(got.rfind("HTTP/1.1 4", 0), 0u) << got.substr(0, 200);
    }
  }
  // Still serving, and the bad requests changed nothing.
  JsonClient fresh(server.port());
  EXPECT_EQ(fresh.get("/health").status, 200);
  const Reply d = fresh.get("/bins/" + bin);
  EXPECT_EQ(d.status, 200);
  EXPECT_EQ(d.body["placements"].size(), 0u);
  EXPECT_EQ(fresh.post(place, json{{"block", {2, 2, 2}}}).status, 200);
  EXPECT_EQ(fresh.get("/bins").body["bins"].size(), 2u);
}

// --- hardening (issue 31): each request that once killed, starved or fooled the service ---

namespace {

// One request on its own connection, the body sent chunked (httplib's payload limit never saw
// chunked bodies).
std::string chunked_request(int port, const std::string& path, const std::string& body, size_t chunk = 8192) {
  std::string req = "POST " + path + " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) +
                    "\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n";
  for (size_t at = 0; at < body.size(); at += chunk) {
    const std::string part = body.substr(at, chunk);
    char size[32];
    std::snprintf(size, sizeof size, "%zx\r\n", part.size());
    req += size + part + "\r\n";
  }
  return req + "0\r\n\r\n";
}

int status_line(const std::string& answer) {
  return answer.rfind("HTTP/1.1 ", 0) == 0 ? std::atoi(answer.c_str() + 9) : -1;
}

}  // namespace

TEST(Serve, DeepNestingInAnyFieldIsA400AndChunkedBodiesObeyMaxBody) {
  REQUIRE_SERVE();
  ServeProcess server(0, {"--max-body", "1000000"});
  JsonClient client(server.port());
  const std::string bin = client.post("/bins", json{{"bin", {10, 10, 10}}}).body["id"];
  const std::string deep = std::string(100000, '[') + std::string(100000, ']');
  for (const std::string field : {"bin", "policy", "id"}) {
    const std::string got = raw_exchange(server.port(), chunked_request(server.port(), "/bins", "{\"" + field + "\":" + deep + "}"));
    EXPECT_EQ(status_line(got), 400) << field << ": " << got.substr(0, 300);
    EXPECT_NE(got.find("deeper than 16 levels"), std::string::npos) << got.substr(0, 300);
    ASSERT_TRUE(server.alive()) << "a deep \"" << field << "\" killed the service";
  }
  for (const std::string field : {"block", "preview", "step"}) {
    const std::string got =
        raw_exchange(server.port(), chunked_request(server.port(), "/bins/" + bin + "/place", "{\"" + field + "\":" + deep + "}"));
    EXPECT_EQ(status_line(got), 400) << field << ": " << got.substr(0, 300);
    ASSERT_TRUE(server.alive()) << "a deep \"" << field << "\" killed the service";
  }
  // 2 MB chunked (in 1-byte chunks for the first kilobyte: framing is not counted as body).
  const std::string big = "{\"bin\":[10,10,10],\"id\":\"" + std::string(2000000, 'a') + "\"}";
  std::string got = raw_exchange(server.port(), chunked_request(server.port(), "/bins", big));
  EXPECT_EQ(status_line(got), 413) << got.substr(0, 300);
  EXPECT_NE(got.find("larger than 1000000 bytes"), std::string::npos) << got.substr(0, 300);
  got = raw_exchange(server.port(), chunked_request(server.port(), "/bins", R"({"bin":[10,10,10]})", 1));
  EXPECT_EQ(status_line(got), 201) << got.substr(0, 300);
  EXPECT_EQ(client.get("/health").status, 200);
}

TEST(Serve, OnlyJsonRequestsForTheBoundHostAndWithTheTokenAreServed) {
  REQUIRE_SERVE();
  const fs::path dir = scratch("token");
  std::ofstream(dir / "token") << "s3cret-token\n";
  ServeProcess server(0, {"--token-file", (dir / "token").string()});
  httplib::Client c("127.0.0.1", server.port());
  const std::string create = R"({"bin":[10,10,10]})";
  // No token, a wrong one, the right one.
  auto r = c.Post("/bins", create, "application/json");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 401) << r->body;
  EXPECT_EQ(r->get_header_value("WWW-Authenticate"), "Bearer");
  c.set_bearer_token_auth("s3cret-tokeN");
  EXPECT_EQ(c.Get("/health")->status, 401);
  c.set_bearer_token_auth("s3cret-token");
  EXPECT_EQ(c.Post("/bins", create, "application/json")->status, 201);
  EXPECT_EQ(c.Get("/health")->status, 200);
  // A page in a browser posts text/plain (no preflight) with its own site as the Host.
  r = c.Post("/bins", create, "text/plain");
  EXPECT_EQ(r->status, 415) << r->body;
  EXPECT_EQ(c.Post("/bins", create, "application/json; charset=utf-8")->status, 201);
  for (const std::string& host : {std::string("evil.example:") + std::to_string(server.port()), std::string("127.0.0.1:1"),
                                  std::string("localhost.evil.example"), std::string("")}) {
    r = c.Post("/bins", httplib::Headers{{"Host", host}}, create, "application/json");
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, 421) << "Host " << host << ": " << r->body;
  }
  EXPECT_EQ(c.Get("/health", httplib::Headers{{"Host", "localhost:" + std::to_string(server.port())}})->status, 200);
  // Beyond loopback without a token: the service says so on stderr.
  const std::string warn = (dir / "warn.txt").string();
  std::system(("timeout -s INT 3 " + grevit_test::kGrevitBinary + " serve --port 0 --host 0.0.0.0 > /dev/null 2> " + warn).c_str());
  EXPECT_NE(read_file(warn).find("warning: listening on 0.0.0.0, beyond loopback, without --token-file"), std::string::npos)
      << read_file(warn);
}

TEST(Serve, ModelsAreNamedAtTheStartAndOnlyRegularFiles) {
  REQUIRE_SERVE();
  const fs::path dir = scratch("models");
  const std::string fifo = (dir / "model.fifo").string();
  ASSERT_EQ(mkfifo(fifo.c_str(), 0600), 0);
  const std::string err = (dir / "err.txt").string();
  auto start = [&](const std::string& flags) {
    const int rc = std::system(("timeout 20 " + grevit_test::kGrevitBinary + " serve --port 0 " + flags + " > /dev/null 2> " + err).c_str());
    return WEXITSTATUS(rc);
  };
  EXPECT_EQ(start("--model a=" + fifo), 1);  // not 124: it did not block in open()
  EXPECT_NE(read_file(err).find("not a regular file"), std::string::npos) << read_file(err);
  EXPECT_EQ(start("--model " + kModel), 2);
  EXPECT_NE(read_file(err).find("expected NAME=FILE"), std::string::npos) << read_file(err);
  // Two models; a request chooses one by name (the first is the default) and no path is shown.
  ServeProcess server(0, {"--model", kModelFlag, "--model=other=" + kModel});
  JsonClient client(server.port());
  const Reply made = client.post("/bins", json{{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"model", "other"}});
  ASSERT_EQ(made.status, 201) << made.raw;
  const Reply d = client.get("/bins/" + made.body["id"].get<std::string>());
  EXPECT_EQ(d.body["model"], "other");
  EXPECT_EQ(d.raw.find(kModel), std::string::npos) << d.raw;
  for (const std::string& path : {std::string("/etc/passwd"), fifo, std::string("/proc/self/root") + kModel}) {
    const Reply r = client.post("/bins", json{{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"model", path}});
    EXPECT_EQ(r.status, 400) << r.raw;
    EXPECT_NE(r.raw.find("unknown model"), std::string::npos) << r.raw;
  }
  EXPECT_EQ(client.get("/health").status, 200);
}

TEST(Serve, AFileSizeLimitFailsTheRequestNotTheService) {
  REQUIRE_SERVE();
  const fs::path journal = scratch("fsize_journal");
  // ulimit -f 4 (KiB per file): an append past it raised SIGXFSZ, whose default action ends the
  // process; a bin's journal reaches it after about 60 placements.
  ServeProcess server(0, {"--journal", journal.string()}, [] {
    const rlimit limit{4096, 4096};
    setrlimit(RLIMIT_FSIZE, &limit);
  });
  JsonClient client(server.port());
  Reply failed;
  for (int b = 0; b < 2 && failed.status < 0; ++b) {
    const Reply made = client.post("/bins", json{{"bin", {10, 10, 10}}});
    if (made.status != 201) {
      failed = made;
      break;
    }
    for (int i = 0; i < 1000; ++i) {
      const Reply r = client.post("/bins/" + made.body["id"].get<std::string>() + "/place", json{{"block", {1, 1, 1}}});
      if (r.status != 200) {
        failed = r;
        break;
      }
    }
  }
  ASSERT_TRUE(server.alive()) << "the service died at the file-size limit";
  EXPECT_EQ(failed.status, 500) << failed.raw;
  EXPECT_NE(failed.raw.find("File too large"), std::string::npos) << failed.raw;
  EXPECT_EQ(failed.raw.find(journal.string()), std::string::npos) << "the journal's path in an answer: " << failed.raw;
  EXPECT_EQ(JsonClient(server.port()).get("/health").status, 200);
}

TEST(Serve, SlowClientsAndHugeHeadersDoNotStarveTheService) {
  REQUIRE_SERVE();
  ServeProcess server(0, {"--workers", "4", "--request-timeout", "1"});
  const int port = server.port();
  // Eight clients (twice the workers) each send a header line every half second, for 12 s: each
  // holds a worker for the request timeout (1 s), not for as long as it trickles.
  std::atomic<bool> stop{false};
  std::vector<std::thread> slow;
  for (int i = 0; i < 8; ++i) {
    slow.emplace_back([&] {
      const int fd = socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in addr{};
      addr.sin_family = AF_INET;
      addr.sin_port = htons(static_cast<uint16_t>(port));
      addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0) {
        (void)!send(fd, "GET /health HTTP/1.1\r\n", 22, MSG_NOSIGNAL);
        for (int k = 0; k < 24 && !stop; ++k) {
          std::this_thread::sleep_for(std::chrono::milliseconds(500));
          if (send(fd, "X-Slow: 1\r\n", 11, MSG_NOSIGNAL) < 0) break;
        }
      }
      close(fd);
    });
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  httplib::Client c("127.0.0.1", port);
  c.set_read_timeout(10);
  const auto t0 = std::chrono::steady_clock::now();
  const auto health = c.Get("/health");
  const double waited = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  stop = true;
  for (auto& t : slow) t.join();
  ASSERT_TRUE(health) << "/health unanswered while slow clients held every worker: " << httplib::to_string(health.error())
                      << " after " << waited << " s";
  EXPECT_EQ(health->status, 200);
  EXPECT_LT(waited, 8.0);  // two rounds of the 1 s timeout, on a loaded machine
  // Header count and size.
  std::string many = "GET /health HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) + "\r\n";
  for (int i = 0; i < 200; ++i) many += "X-H" + std::to_string(i) + ": 1\r\n";
  std::string got = raw_exchange(port, many + "\r\n");
  EXPECT_EQ(status_line(got), 431) << got.substr(0, 300);
  std::string large = "GET /health HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) + "\r\n";
  for (int i = 0; i < 10; ++i) large += "X-Big" + std::to_string(i) + ": " + std::string(4000, 'x') + "\r\n";
  got = raw_exchange(port, large + "\r\n");
  EXPECT_EQ(status_line(got), 431) << got.substr(0, 300);
  EXPECT_EQ(JsonClient(port).get("/health").status, 200);
}

TEST(Serve, APlannerDecisionStopsWhenItsClientDisconnects) {
  REQUIRE_SERVE();
  ServeProcess server(0, {"--model", kModelFlag});
  JsonClient client(server.port());
  // Minutes of rollouts per decision, inside the settings' budget and the 60 s decision cap.
  const Reply made = client.post("/bins", json{{"bin", {10, 10, 10}}, {"policy", "grevit"}, {"futures", 30000}, {"top_actions", 32}});
  ASSERT_EQ(made.status, 201) << made.raw;
  const std::string id = made.body["id"];
  const std::string body = json{{"block", {3, 3, 3}}}.dump();
  // The client sends the placement and leaves at once.
  (void)raw_exchange(server.port(), "POST /bins/" + id + "/place HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(server.port()) +
                                        "\r\nContent-Type: application/json\r\nContent-Length: " +
                                        std::to_string(body.size()) + "\r\n\r\n" + body);
  // The bin's next request waits for that decision: it must have stopped, not run on for minutes.
  const auto t0 = std::chrono::steady_clock::now();
  const Reply d = client.get("/bins/" + id);
  EXPECT_EQ(d.status, 200) << d.raw;
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 5.0);
  EXPECT_EQ(d.body["placements"].size(), 0u);
}

TEST(Serve, AMillimetreBinAnswersInMillimetresThePlacementsOfItsCells) {
  REQUIRE_SERVE();
  ServeProcess server(0, {});
  JsonClient client(server.port());
  // 1200 x 800 x 1500 mm at 25 mm per cell is 48 x 32 x 60 cells; boxes a little short of whole
  // cells (b * 25 - 0.5 mm) play as the cells b.
  const auto& set = shipped("random");
  for (size_t s = 0; s < 3; ++s) {
    const std::string mm = client.post("/bins", json{{"bin", {1200, 800, 1500}}, {"resolution_mm", 25}}).body["id"];
    const std::string cells = client.post("/bins", json{{"bin", {48, 32, 60}}}).body["id"];
    for (size_t i = 0; i < set[s].size(); ++i) {
      const bpp::Block& b = set[s][i];
      const Reply a = client.post("/bins/" + mm + "/place",
                                  json{{"block", {b.x * 25 - 0.5, b.y * 25 - 0.5, b.z * 25 - 0.5}}, {"step", i}});
      const Reply c = client.post("/bins/" + cells + "/place", json{{"block", block_json(b)}, {"step", i}});
      ASSERT_EQ(a.status, 200) << a.raw;
      ASSERT_EQ(c.status, 200) << c.raw;
      ASSERT_EQ(a.body["placed"], c.body["placed"]);
      if (!c.body["placed"].get<bool>()) break;
      EXPECT_EQ(a.body["x"].get<double>(), c.body["x"].get<int>() * 25.0) << a.raw;
      EXPECT_EQ(a.body["z"].get<double>(), c.body["z"].get<int>() * 25.0) << a.raw;
      EXPECT_EQ(a.body["cells"]["extents"], c.body["extents"]);
      EXPECT_EQ(a.body["ratio"], c.body["ratio"]);
    }
  }
  // Refusals name the field, and the service keeps serving.
  const Reply big = client.post("/bins", json{{"bin", {3000, 800, 1500}}, {"resolution_mm", 25}});
  EXPECT_EQ(big.status, 400) << big.raw;
  EXPECT_NE(big.raw.find("bin[0]"), std::string::npos) << big.raw;
  EXPECT_NE(big.raw.find("kMaxBinSide"), std::string::npos) << big.raw;
  const std::string id = client.post("/bins", json{{"bin", {1200, 800, 1500}}, {"resolution_mm", 25}}).body["id"];
  const Reply huge = client.post("/bins/" + id + "/place", json{{"block", {1300, 900, 1600}}});
  EXPECT_EQ(huge.status, 422) << huge.raw;
  EXPECT_NE(huge.raw.find("block"), std::string::npos) << huge.raw;
  const Reply negative = client.post("/bins/" + id + "/place", json{{"block", {100, -100, 100}}});
  EXPECT_EQ(negative.status, 400) << negative.raw;
  EXPECT_NE(negative.raw.find("block[1]"), std::string::npos) << negative.raw;
  EXPECT_EQ(client.post("/bins/" + id + "/place", json{{"block", {1200, 800, 1500}}}).body["x"], 0.0);
}
