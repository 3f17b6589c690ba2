// grevit serve: the placement service over HTTP/JSON (cpp-httplib, nlohmann-json). The bins, their
// policies and the journal are service/bin_service.h, the endpoints service/api.h; this file puts
// them on the wire and guards the wire: per-connection limits (request head size and lines, a
// deadline for each request's arrival, the body limit for chunked bodies too), the Host header,
// the bearer token and the Content-Type.
#include <arpa/inet.h>
#include <netdb.h>
#include <omp.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cstring>
#include <fstream>
#include <iostream>
#include <sstream>
#include <thread>

#include <httplib.h>
#include <nlohmann/json.hpp>

#include "bpp/error.h"
#include "commands.h"
#include "flags.h"
#include "service/api.h"
#include "service/bin_service.h"
#include "service/request_json.h"

namespace grevit::cli {

namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

// A request's line and headers together at most, and its header lines at most: what a client of
// this JSON API sends is a few hundred bytes in under ten lines.
constexpr size_t kMaxHeadBytes = 32 * 1024;
constexpr size_t kMaxHeaderLines = 100;
constexpr int kIoTimeoutMs = 5000;  // one read or write waiting at most (httplib's default)

// One client connection, read through a buffer. From the first byte of a request until its body
// has been read the request runs against a deadline, so a client sending a header line every
// few seconds holds a worker for --request-timeout at most, not for ever; and the request's line
// and headers are counted, so a client cannot send unbounded headers.
class Connection : public httplib::Stream {
 public:
  enum class Refusal { None, HeadTooLarge, TooManyHeaders, TimedOut };

  Connection(int sock, std::chrono::milliseconds request_timeout) : sock_(sock), request_timeout_(request_timeout) {}

  bool is_readable() const override { return pos_ < len_ || wait(POLLIN, kIoTimeoutMs); }
  bool is_writable() const override { return wait(POLLOUT, kIoTimeoutMs); }

  ssize_t read(char* ptr, size_t size) override {
    while (pos_ == len_) {
      int wait_ms = kIoTimeoutMs;
      if (!working_) {
        // Rounded up: a wait that ends a fraction of a millisecond early must not end the read
        // without the refusal (the connection would go on to its next request, deadline renewed).
        const auto left = std::chrono::ceil<std::chrono::milliseconds>(deadline_ - Clock::now()).count();
        if (left <= 0) return refuse(Refusal::TimedOut);
        wait_ms = static_cast<int>(std::min<long>(wait_ms, left));
      }
      if (!wait(POLLIN, wait_ms)) {
        if (!working_) continue;  // the deadline decides
        return fail();
      }
      ssize_t n;
      do n = ::recv(sock_, buffer_, sizeof buffer_, 0);
      while (n < 0 && errno == EINTR);
      if (n <= 0) return n < 0 ? fail() : (must_close_ = true, 0);
      pos_ = 0;
      len_ = static_cast<size_t>(n);
    }
    const size_t n = std::min(size, len_ - pos_);
    if (in_head_) {
      if (head_bytes_ + n > kMaxHeadBytes) return refuse(Refusal::HeadTooLarge);
      head_lines_ += static_cast<size_t>(std::count(buffer_ + pos_, buffer_ + pos_ + n, '\n'));
      if (head_lines_ > kMaxHeaderLines + 2) return refuse(Refusal::TooManyHeaders);  // + request and blank line
      head_bytes_ += n;
    }
    std::memcpy(ptr, buffer_ + pos_, n);
    pos_ += n;
    return static_cast<ssize_t>(n);
  }

  ssize_t write(const char* ptr, size_t size) override {
    if (!is_writable()) return -1;
    return ::send(sock_, ptr, size, MSG_NOSIGNAL);
  }
  void get_remote_ip_and_port(std::string& ip, int& port) const override { address(true, ip, port); }
  void get_local_ip_and_port(std::string& ip, int& port) const override { address(false, ip, port); }
  socket_t socket() const override { return sock_; }

  // Waits (in short slices, so that a stopping server is not held up) for the next request.
  bool next_request(const httplib::Server& server, time_t keep_alive_s) {
    const auto until = Clock::now() + std::chrono::seconds(keep_alive_s);
    while (pos_ == len_ && !wait(POLLIN, 100))
      if (!server.is_running() || Clock::now() >= until) return false;
    in_head_ = true;
    working_ = false;
    head_bytes_ = head_lines_ = 0;
    deadline_ = Clock::now() + request_timeout_;
    refusal_ = Refusal::None;
    return true;
  }
  void head_read() { in_head_ = false; }
  void body_read() { working_ = true; }

  Refusal refusal() const { return refusal_; }
  // Whether the client has closed (or half-closed) its side: no one will read the answer. Safe
  // to call from any thread.
  bool client_gone() const {
    pollfd p{sock_, POLLRDHUP, 0};
    return ::poll(&p, 1, 0) > 0 && (p.revents & (POLLRDHUP | POLLHUP | POLLERR));
  }
  // The rest of the connection cannot be trusted to start a request (a body left unread, a
  // limit hit): it is closed after this answer.
  void close_after_answer() { must_close_ = true; }
  bool must_close() const { return must_close_; }

 private:
  ssize_t refuse(Refusal r) {
    refusal_ = r;
    return fail();
  }
  // A read that failed leaves the connection mid-request: it is closed after the answer.
  ssize_t fail() {
    must_close_ = true;
    return -1;
  }
  bool wait(short events, int ms) const {
    pollfd p{sock_, events, 0};
    int r;
    do r = ::poll(&p, 1, ms);
    while (r < 0 && errno == EINTR);
    return r > 0;
  }
  void address(bool peer, std::string& ip, int& port) const {
    sockaddr_storage a{};
    socklen_t len = sizeof a;
    const int rc = peer ? ::getpeername(sock_, reinterpret_cast<sockaddr*>(&a), &len)
                        : ::getsockname(sock_, reinterpret_cast<sockaddr*>(&a), &len);
    char host[NI_MAXHOST], serv[NI_MAXSERV];
    if (rc != 0 || ::getnameinfo(reinterpret_cast<sockaddr*>(&a), len, host, sizeof host, serv, sizeof serv,
                                 NI_NUMERICHOST | NI_NUMERICSERV) != 0)
      return;
    ip = host;
    port = std::atoi(serv);
  }

  int sock_;
  std::chrono::milliseconds request_timeout_;
  char buffer_[4096];
  size_t pos_ = 0, len_ = 0;
  bool in_head_ = false, working_ = true, must_close_ = false;
  size_t head_bytes_ = 0, head_lines_ = 0;
  Clock::time_point deadline_;
  Refusal refusal_ = Refusal::None;
};

// The connection the calling worker thread serves (httplib runs a connection's handlers on the
// thread that reads it).
thread_local Connection* current_connection = nullptr;

// httplib's server with its connection loop replaced, so that every request is read through a
// Connection (httplib 0.11 has no head limits or request deadline of its own).
class GuardedServer : public httplib::Server {
 public:
  std::chrono::milliseconds request_timeout{10000};

 private:
  bool process_and_close_socket(socket_t sock) override {
    Connection conn(sock, request_timeout);
    current_connection = &conn;
    bool ok = true;
    for (size_t left = keep_alive_max_count_; left > 0 && conn.next_request(*this, keep_alive_timeout_sec_); --left) {
      bool closed = false;
      ok = process_request(conn, left == 1, closed, nullptr);
      if (!ok || closed || conn.must_close()) break;
    }
    current_connection = nullptr;
    ::shutdown(sock, SHUT_RDWR);
    ::close(sock);
    return ok;
  }
};

void send(httplib::Response& res, const service::Reply& reply) {
  res.status = reply.status;
  // Invalid UTF-8 (echoed from a bad request into a message) is replaced, never a throw.
  res.set_content(reply.body.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
}

void send_error(httplib::Response& res, int status, const std::string& message) {
  send(res, service::error_reply(status, message));
}

// A refusal answered before the body was read: the connection closes after it.
void refuse(httplib::Response& res, int status, const std::string& message) {
  if (current_connection) current_connection->close_after_answer();
  res.set_header("Connection", "close");
  send_error(res, status, message);
}

// What the service answers when the request never reached a handler (httplib's own 4xx).
void transport_error(const httplib::Request& req, httplib::Response& res, size_t max_body) {
  const auto refusal = current_connection ? current_connection->refusal() : Connection::Refusal::None;
  if (refusal == Connection::Refusal::HeadTooLarge)
    return refuse(res, 431, "request line and headers larger than " + std::to_string(kMaxHeadBytes) + " bytes");
  if (refusal == Connection::Refusal::TooManyHeaders)
    return refuse(res, 431, "more than " + std::to_string(kMaxHeaderLines) + " header lines");
  if (refusal == Connection::Refusal::TimedOut) return refuse(res, 408, "the request did not arrive in time");
  switch (res.status) {
    case 400: return send_error(res, 400, "malformed HTTP request");
    case 404: return send_error(res, 404, "no endpoint " + req.method + " " + service::json_quoted(req.path) +
                                              " (endpoints: " + service::kEndpoints + ")");
    case 413: return send_error(res, 413, "request body larger than " + std::to_string(max_body) + " bytes");
    case 414: return send_error(res, 414, "request URI too long");
    default: return send_error(res, res.status, "request refused (HTTP " + std::to_string(res.status) + ")");
  }
}

// The address kinds that decide which Host names are this service's.
struct BoundAddress {
  std::string host;
  int port = 0;
  bool loopback = false;  // 127.0.0.0/8, ::1, localhost
  bool wildcard = false;  // every interface (0.0.0.0, ::): any IP literal may be how clients reach it
};

BoundAddress bound_address(const std::string& host, int port) {
  BoundAddress b{host, port};
  in_addr v4{};
  in6_addr v6{};
  if (host == "localhost") b.loopback = true;
  else if (::inet_aton(host.c_str(), &v4) != 0) {
    const uint32_t a = ntohl(v4.s_addr);
    b.loopback = (a >> 24) == 127;
    b.wildcard = a == 0;
  } else if (::inet_pton(AF_INET6, host.c_str(), &v6) == 1) {
    b.loopback = IN6_IS_ADDR_LOOPBACK(&v6);
    b.wildcard = IN6_IS_ADDR_UNSPECIFIED(&v6);
  }
  return b;
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

// Whether a Host header names this service. A page of another site whose name resolves to this
// machine (DNS rebinding) sends its own name: refused, as is every name but the bound one.
bool host_allowed(const std::string& header, const BoundAddress& b) {
  std::string name = lower(header), port = "80";
  if (!name.empty() && name[0] == '[') {
    const size_t close = name.find(']');
    if (close == std::string::npos) return false;
    const std::string after = name.substr(close + 1);
    if (!after.empty() && (after[0] != ':' || after.size() == 1)) return false;
    if (!after.empty()) port = after.substr(1);
    name = name.substr(1, close - 1);
  } else if (const size_t colon = name.rfind(':'); colon != std::string::npos) {
    port = name.substr(colon + 1);
    name = name.substr(0, colon);
  }
  if (port != std::to_string(b.port) || name.empty()) return false;
  if (name == lower(b.host)) return true;
  if (b.loopback && (name == "localhost" || name == "127.0.0.1" || name == "::1")) return true;
  if (b.wildcard) {
    in_addr v4{};
    in6_addr v6{};
    char here[256] = {};
    if (::inet_pton(AF_INET, name.c_str(), &v4) == 1 || ::inet_pton(AF_INET6, name.c_str(), &v6) == 1) return true;
    if (::gethostname(here, sizeof here - 1) == 0 && name == lower(here)) return true;
  }
  return false;
}

// The token of --token-file: the file's text without trailing white space, printable ASCII.
std::string read_token(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0 || !S_ISREG(st.st_mode))
    throw bpp::InputError("--token-file " + path + ": not a readable regular file");
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  std::string token = ss.str();
  while (!token.empty() && std::isspace(static_cast<unsigned char>(token.back()))) token.pop_back();
  if (token.empty() || token.size() > 4096 ||
      !std::all_of(token.begin(), token.end(), [](unsigned char c) { return c > 0x20 && c < 0x7f; }))
    throw bpp::InputError("--token-file " + path + ": expected one line of 1 to 4096 printable ASCII characters, "
                          "without spaces");
  return token;
}

// Compares in time independent of where the strings differ.
bool same_secret(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

// Content-Type application/json, parameters (charset) allowed.
bool is_json(const std::string& content_type) {
  const std::string t = lower(content_type.substr(0, content_type.find(';')));
  const size_t b = t.find_first_not_of(" \t"), e = t.find_last_not_of(" \t");
  return b != std::string::npos && t.substr(b, e - b + 1) == "application/json";
}

}  // namespace

int cmd_serve(const std::vector<std::string>& args) {
  Flags flags("serve",
              "Serves the packer over HTTP/JSON: POST /bins opens a bin with a policy, POST /bins/{id}/place\n"
              "places one block, GET /bins/{id} shows it, GET /bins lists, DELETE /bins/{id} removes,\n"
              "GET /health. With --journal every decision is synced to DIR before it is answered, and a\n"
              "restart on the same DIR restores every open bin. Requests choose models by the names given\n"
              "here and name no files. POST bodies must be Content-Type application/json; the Host header\n"
              "must name the bound address. docs/service.md.",
              {{"port", "P", "TCP port (0: any free port; the one taken is printed)", true, ""},
               {"host", "ADDR", "address to listen on (beyond loopback: use --token-file)", false, "127.0.0.1"},
               {"journal", "DIR", "journal folder (one file per bin); without it bins live in memory only", false, ""},
               {"model", "NAME=FILE", "load FILE at the start as model NAME (repeatable); the first is the model of "
                "\"grevit\" bins that name no \"model\"", false, ""},
               {"token-file", "FILE", "require \"Authorization: Bearer <the file's first line>\" on every request",
                false, ""},
               {"threads", "N", "OpenMP threads per decision (the critic's kernels, the rollout planner)", false, "1"},
               {"workers", "N", "HTTP worker threads (one per open connection)", false, "32"},
               {"max-body", "BYTES", "largest request body accepted, chunked or not (larger: 413)", false, "65536"},
               {"max-bins", "N", "open bins at most (a create beyond: 429)", false, "10000"},
               {"max-decision-budget", "N", "a grevit bin's planner settings multiplied (lookahead x top_actions x "
                "futures, or x expansions for MCTS) at most", false, std::to_string(1L << 20)},
               {"decision-timeout", "S", "seconds a planner's decision may take (then 503, nothing placed); it also "
                "stops when the client disconnects", false, "60"},
               {"request-timeout", "S", "seconds a client has to send each request's headers and body (then 408)",
                false, "10"}});
  // --model repeats, which Flags (one value per name) does not: its values are taken out first.
  std::vector<std::string> rest;
  service::ServiceConfig config;
  for (size_t i = 0; i < args.size(); ++i) {
    std::string value;
    if (args[i] == "--model") {
      if (i + 1 == args.size()) throw UsageError("--model needs a value: NAME=FILE");
      value = args[++i];
    } else if (args[i].rfind("--model=", 0) == 0) {
      value = args[i].substr(8);
    } else {
      rest.push_back(args[i]);
      continue;
    }
    const size_t eq = value.find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == value.size())
      throw UsageError("--model " + value + ": expected NAME=FILE (requests choose the model by NAME)");
    config.models.push_back({value.substr(0, eq), value.substr(eq + 1)});
  }
  if (!flags.parse(rest)) return 0;
  const int port = static_cast<int>(flags.get_int("port", 0, 65535));
  const std::string host = flags.get("host");
  const int threads = static_cast<int>(flags.get_int("threads", 1, 256));
  const int workers = static_cast<int>(flags.get_int("workers", 1, 1024));
  const size_t max_body = static_cast<size_t>(flags.get_int("max-body", 64, 1L << 30));
  if (flags.has("journal")) config.journal_dir = flags.get("journal");
  config.max_bins = static_cast<size_t>(flags.get_int("max-bins", 1, 100000000));
  config.max_decision_budget = flags.get_int("max-decision-budget", 1, 1L << 40);
  config.decision_timeout_s = flags.get_double("decision-timeout", 0.001, 86400);
  const long request_timeout = flags.get_int("request-timeout", 1, 3600);
  const std::string token = flags.has("token-file") ? read_token(flags.get("token-file")) : "";

  // SIGINT / SIGTERM stop the server from a thread of their own; the workers never see them.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);
  signal(SIGPIPE, SIG_IGN);
  // Under a file-size limit (ulimit -f) a journal append past it must fail with EFBIG and be
  // answered as an error, not kill the service.
  signal(SIGXFSZ, SIG_IGN);

  service::BinService bins(config);  // loads the models, replays the journal
  GuardedServer server;
  server.request_timeout = std::chrono::seconds(request_timeout);
  server.new_task_queue = [workers] { return new httplib::ThreadPool(static_cast<size_t>(workers)); };
  server.set_payload_max_length(max_body);
  server.set_keep_alive_max_count(100000);
  server.set_tcp_nodelay(true);  // answers are small: without it Nagle and delayed ACKs add 40 ms each

  BoundAddress bound;  // set once bound, before the first request
  // After the request's head, before its body: the checks that need no body.
  server.set_pre_routing_handler([&](const httplib::Request& req, httplib::Response& res) {
    if (current_connection) current_connection->head_read();
    using R = httplib::Server::HandlerResponse;
    if (req.method != "GET" && req.method != "POST" && req.method != "DELETE") {
      refuse(res, 404, "no endpoint " + req.method + " " + service::json_quoted(req.path) + " (endpoints: " +
                           service::kEndpoints + ")");
      return R::Handled;
    }
    if (!req.has_header("Host") || !host_allowed(req.get_header_value("Host"), bound)) {
      refuse(res, 421, "Host " + service::json_quoted(req.get_header_value("Host")) + " is not this service's address (" +
                           bound.host + ":" + std::to_string(bound.port) + ")");
      return R::Handled;
    }
    if (!token.empty() && !same_secret(req.get_header_value("Authorization"), "Bearer " + token)) {
      res.set_header("WWW-Authenticate", "Bearer");
      refuse(res, 401, "this service needs \"Authorization: Bearer <token>\" (its --token-file)");
      return R::Handled;
    }
    if (req.method == "POST" && !is_json(req.get_header_value("Content-Type"))) {
      refuse(res, 415, "Content-Type " + service::json_quoted(req.get_header_value("Content-Type")) +
                           ": request bodies must be application/json");
      return R::Handled;
    }
    return R::Unhandled;
  });

  // Every handler answers JSON (service::respond never throws for a request).
  auto answer = [&bins, threads](const httplib::Request& req, httplib::Response& res, const std::string& body) {
    if (current_connection) current_connection->body_read();
    omp_set_num_threads(threads);
    const Connection* conn = current_connection;
    const service::Reply reply =
        service::respond(bins, req.method, req.path, body, [conn] { return conn && conn->client_gone(); });
    if (reply.status >= 500) std::cerr << "grevit serve: " << req.method << " " << req.path << ": " << reply.body["error"] << std::endl;
    send(res, reply);
  };
  // Bodies are read here, not by httplib: its own limit does not apply to chunked bodies.
  auto with_body = [&answer, max_body](const httplib::Request& req, httplib::Response& res,
                                       const httplib::ContentReader& read) {
    std::string body;
    bool too_large = false;
    const bool ok = read([&](const char* data, size_t n) {
      if (n > max_body - body.size()) return !(too_large = true);
      body.append(data, n);
      return true;
    });
    if (!ok || too_large) {
      if (current_connection) current_connection->body_read();
      if (too_large || res.status == 413)
        return refuse(res, 413, "request body larger than " + std::to_string(max_body) + " bytes");
      if (current_connection && current_connection->refusal() == Connection::Refusal::TimedOut)
        return refuse(res, 408, "the request body did not arrive in time");
      return refuse(res, 400, "the request body could not be read (cut short, or a malformed chunked encoding)");
    }
    answer(req, res, body);
  };
  server.Post(".*", with_body);
  server.Delete(".*", with_body);
  server.Get(".*", [&answer](const httplib::Request& req, httplib::Response& res) { answer(req, res, ""); });
  server.set_error_handler([max_body](const httplib::Request& req, httplib::Response& res) {
    if (res.body.empty()) transport_error(req, res, max_body);
  });

  // SO_REUSEADDR only (httplib's default adds SO_REUSEPORT, which would let a second service
  // share the port silently); the socket is kept to widen its backlog below.
  int listen_socket = -1;
  server.set_socket_options([&listen_socket](int sock) {
    const int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
    listen_socket = sock;
  });
  const int taken = port == 0 ? server.bind_to_any_port(host) : (server.bind_to_port(host, port) ? port : -1);
  if (taken < 0) throw bpp::InputError("grevit serve: cannot listen on " + host + ":" + std::to_string(port));
  bound = bound_address(host, taken);
  if (!bound.loopback && token.empty())
    std::cerr << "grevit serve: warning: listening on " << host << ", beyond loopback, without --token-file: "
              << "anyone who can reach this address can create bins and place blocks" << std::endl;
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
  std::cout << "grevit serve: listening on http://" << host << ":" << taken;
  if (!config.journal_dir.empty())
    std::cout << " (journal " << config.journal_dir << ": " << r.bins << " bin(s) restored, " << r.placements
              << " decision(s) replayed, " << r.torn_tails << " torn line(s) dropped)";
  std::cout << std::endl;
  server.listen_after_bind();
  std::cout << "grevit serve: stopped" << std::endl;
  return 0;
}

}  // namespace grevit::cli
