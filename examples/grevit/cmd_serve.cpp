// grevit serve: the placement service over HTTP/JSON (cpp-httplib, nlohmann-json). The bins, their
// policies and the journal are service/bin_service.h; this file only maps HTTP to it.
#include <omp.h>
#include <pthread.h>
#include <signal.h>
#include <sys/socket.h>

#include <iostream>
#include <thread>

#include <httplib.h>
#include <nlohmann/json.hpp>

#include "bpp/error.h"
#include "commands.h"
#include "flags.h"
#include "service/bin_service.h"

namespace grevit::cli {

namespace {

using nlohmann::json;

void send(httplib::Response& res, int status, const json& body) {
  res.status = status;
  // Invalid UTF-8 (echoed from a bad request into a message) is replaced, never a throw.
  res.set_content(body.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
}

void send_error(httplib::Response& res, int status, const std::string& message) {
  send(res, status, {{"error", message}, {"status", status}});
}

json parse_body(const httplib::Request& req) {
  try {
    return json::parse(req.body);
  } catch (const json::parse_error& e) {
    throw service::RequestError(400, std::string("malformed JSON body: ") + e.what());
  }
}

// What the service answers when the request never reached a handler (httplib's own 4xx).
std::string transport_error(const httplib::Request& req, int status, size_t max_body) {
  switch (status) {
    case 400: return "malformed HTTP request";
    case 404: return "no endpoint " + req.method + " " + req.path +
                     " (endpoints: POST /bins, GET /bins, GET|DELETE /bins/{id}, POST /bins/{id}/place, GET /health)";
    case 413: return "request body larger than " + std::to_string(max_body) + " bytes";
    case 414: return "request URI too long";
    default: return "request refused (HTTP " + std::to_string(status) + ")";
  }
}

}  // namespace

int cmd_serve(const std::vector<std::string>& args) {
  Flags flags("serve",
              "Serves the packer over HTTP/JSON: POST /bins opens a bin with a policy, POST /bins/{id}/place\n"
              "places one block, GET /bins/{id} shows it, GET /bins lists, DELETE /bins/{id} removes,\n"
              "GET /health. With --journal every decision is synced to DIR before it is answered, and a\n"
              "restart on the same DIR restores every open bin. README.md, \"The placement service\".",
              {{"port", "P", "TCP port (0: any free port; the one taken is printed)", true, ""},
               {"host", "ADDR", "address to listen on", false, "127.0.0.1"},
               {"journal", "DIR", "journal folder (one file per bin); without it bins live in memory only", false, ""},
               {"model", "FILE", "model of \"grevit\" bins that name no \"model\"", false, ""},
               {"threads", "N", "OpenMP threads per decision (the critic's kernels, the rollout planner)", false, "1"},
               {"workers", "N", "HTTP worker threads (one per open connection)", false, "32"},
               {"max-body", "BYTES", "largest request body accepted (larger: 413)", false, "65536"},
               {"max-bins", "N", "open bins at most (a create beyond: 429)", false, "10000"}});
  if (!flags.parse(args)) return 0;
  const int port = static_cast<int>(flags.get_int("port", 0, 65535));
  const std::string host = flags.get("host");
  const int threads = static_cast<int>(flags.get_int("threads", 1, 256));
  const int workers = static_cast<int>(flags.get_int("workers", 1, 1024));
  const size_t max_body = static_cast<size_t>(flags.get_int("max-body", 64, 1L << 30));
  service::ServiceConfig config;
  if (flags.has("journal")) config.journal_dir = flags.get("journal");
  if (flags.has("model")) config.default_model = flags.get("model");
  config.max_bins = static_cast<size_t>(flags.get_int("max-bins", 1, 100000000));

  // SIGINT / SIGTERM stop the server from a thread of their own; the workers never see them.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);
  signal(SIGPIPE, SIG_IGN);

  service::BinService bins(config);  // replays the journal first
  httplib::Server server;
  server.new_task_queue = [workers] { return new httplib::ThreadPool(static_cast<size_t>(workers)); };
  server.set_payload_max_length(max_body);
  server.set_keep_alive_max_count(100000);
  server.set_tcp_nodelay(true);  // answers are small: without it Nagle and delayed ACKs add 40 ms each

  // Every handler answers JSON; a RequestError is its 4xx, anything else a 500 naming it.
  auto handle = [threads](auto&& fn) {
    return [threads, fn](const httplib::Request& req, httplib::Response& res) {
      omp_set_num_threads(threads);
      try {
        fn(req, res);
      } catch (const service::RequestError& e) {
        send_error(res, e.status(), e.what());
      } catch (const std::exception& e) {
        send_error(res, 500, std::string("internal error: ") + e.what());
      }
    };
  };
  server.Get("/health", handle([](const httplib::Request&, httplib::Response& res) { send(res, 200, {{"status", "ok"}}); }));
  server.Post("/bins", handle([&bins](const httplib::Request& req, httplib::Response& res) {
    const json answer = bins.create(parse_body(req));
    send(res, answer["created"].get<bool>() ? 201 : 200, answer);
  }));
  server.Get("/bins", handle([&bins](const httplib::Request&, httplib::Response& res) { send(res, 200, bins.list()); }));
  server.Post(R"(/bins/([^/]+)/place)", handle([&bins](const httplib::Request& req, httplib::Response& res) {
    send(res, 200, bins.place(req.matches[1], parse_body(req)));
  }));
  server.Get(R"(/bins/([^/]+))", handle([&bins](const httplib::Request& req, httplib::Response& res) {
    send(res, 200, bins.describe(req.matches[1]));
  }));
  server.Delete(R"(/bins/([^/]+))", handle([&bins](const httplib::Request& req, httplib::Response& res) {
    bins.remove(req.matches[1]);
    send(res, 200, {{"deleted", req.matches[1].str()}});
  }));
  server.set_error_handler([max_body](const httplib::Request& req, httplib::Response& res) {
    if (res.body.empty()) send_error(res, res.status, transport_error(req, res.status, max_body));
  });

  // SO_REUSEADDR only (httplib's default adds SO_REUSEPORT, which would let a second service
  // share the port silently); the socket is kept to widen its backlog below.
  int listen_socket = -1;
  server.set_socket_options([&listen_socket](int sock) {
    const int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
    listen_socket = sock;
  });
  const int bound = port == 0 ? server.bind_to_any_port(host) : (server.bind_to_port(host, port) ? port : -1);
  if (bound < 0) throw bpp::InputError("grevit serve: cannot listen on " + host + ":" + std::to_string(port));
  // httplib 0.11 listens with a backlog of 5: a burst of clients connecting at once on a busy
  // machine overflows it and connections are cut. Listening again only widens the queue.
  if (listen_socket >= 0) ::listen(listen_socket, SOMAXCONN);
  std::thread stopper([&server, stop_signals] {
    int sig = 0;
    sigwait(&stop_signals, &sig);
    server.stop();
  });
  stopper.detach();
  const auto& r = bins.recovery();
  std::cout << "grevit serve: listening on http://" << host << ":" << bound;
  if (!config.journal_dir.empty())
    std::cout << " (journal " << config.journal_dir << ": " << r.bins << " bin(s) restored, " << r.placements
              << " decision(s) replayed, " << r.torn_tails << " torn line(s) dropped)";
  std::cout << std::endl;
  server.listen_after_bind();
  std::cout << "grevit serve: stopped" << std::endl;
  return 0;
}

}  // namespace grevit::cli
