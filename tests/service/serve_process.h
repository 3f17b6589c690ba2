// Runs `grevit serve` as a child process for the HTTP tests, and a small JSON client for it.
#pragma once

#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <functional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <httplib.h>
#include <nlohmann/json.hpp>

namespace grevit_test {

inline const std::string kGrevitBinary = std::string(GREVIT_BINARY_DIR) + "/examples/grevit";

class ServeProcess {
 public:
  // Starts `grevit serve --port <port> <extra...>` and waits (up to 60 s) for its "listening" line.
  // `in_child` runs in the child before the exec (e.g. to set a resource limit).
  ServeProcess(int port, const std::vector<std::string>& extra, const std::function<void()>& in_child = nullptr) {
    int fds[2];
    if (pipe(fds) != 0) throw std::runtime_error("pipe failed");
    std::vector<std::string> args = {kGrevitBinary, "serve", "--port", std::to_string(port)};
    args.insert(args.end(), extra.begin(), extra.end());
    pid_ = fork();
    if (pid_ < 0) throw std::runtime_error("fork failed");
    if (pid_ == 0) {
      dup2(fds[1], 1);
      if (in_child) in_child();
      close(fds[0]);
      close(fds[1]);
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    close(fds[1]);
    out_ = fds[0];
    std::string line;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (line.find('\n') == std::string::npos) {
      pollfd p{out_, POLLIN, 0};
      if (std::chrono::steady_clock::now() > deadline || poll(&p, 1, 1000) < 0) break;
      if (!(p.revents & (POLLIN | POLLHUP))) continue;
      char c;
      if (read(out_, &c, 1) != 1) break;
      line += c;
    }
    const std::string marker = "listening on http://127.0.0.1:";
    const size_t at = line.find(marker);
    if (at == std::string::npos) {
      kill_now();
      throw std::runtime_error("grevit serve did not start; it printed: " + line);
    }
    port_ = std::stoi(line.substr(at + marker.size()));
    first_line_ = line;
  }
  ~ServeProcess() { stop(); }
  ServeProcess(const ServeProcess&) = delete;
  ServeProcess& operator=(const ServeProcess&) = delete;

  int port() const { return port_; }
  const std::string& first_line() const { return first_line_; }
  // Whether the server still runs (a dead child is reaped here: kill(pid, 0) succeeds on a zombie).
  bool alive() {
    if (pid_ <= 0) return false;
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == 0) return true;
    pid_ = -1;
    close(out_);
    return false;
  }

  // SIGKILL: no chance to flush or clean up anything.
  void kill_now() { finish(SIGKILL); }
  // SIGTERM: the server stops; returns its exit status.
  int stop() { return finish(SIGTERM); }

 private:
  int finish(int sig) {
    if (pid_ <= 0) return -1;
    ::kill(pid_, sig);
    int status = 0;
    waitpid(pid_, &status, 0);
    pid_ = -1;
    close(out_);
    return status;
  }
  pid_t pid_ = -1;
  int out_ = -1;
  int port_ = 0;
  std::string first_line_;
};

struct Reply {
  int status = -1;  // -1: no answer (connection refused or cut)
  nlohmann::json body;
  std::string raw;  // the body, or the transport error when there is no answer
};

// One keep-alive connection to the service.
class JsonClient {
 public:
  explicit JsonClient(int port) : client_("127.0.0.1", port) {
    client_.set_keep_alive(true);
    client_.set_tcp_nodelay(true);
    client_.set_connection_timeout(5);
    client_.set_read_timeout(60);
  }
  Reply post(const std::string& path, const std::string& body) { return reply(client_.Post(path, body, "application/json")); }
  Reply post(const std::string& path, const nlohmann::json& body) { return post(path, body.dump()); }
  Reply get(const std::string& path) { return reply(client_.Get(path)); }
  Reply del(const std::string& path) { return reply(client_.Delete(path)); }
  httplib::Client& raw() { return client_; }

 private:
  static Reply reply(const httplib::Result& r) {
    Reply out;
    if (!r) {
      out.raw = "no answer: " + httplib::to_string(r.error());
      return out;
    }
    out.status = r->status;
    out.raw = r->body;
    out.body = nlohmann::json::parse(r->body, nullptr, false);
    return out;
  }
  httplib::Client client_;
};

}  // namespace grevit_test
