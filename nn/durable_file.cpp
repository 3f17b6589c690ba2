#include "nn/durable_file.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <stdexcept>

namespace grevit::nn {

namespace {

// fsync of a file or a folder, opened read-only (enough for fsync on Linux).
bool sync_path(const std::string& path, bool directory) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | (directory ? O_DIRECTORY : 0));
  if (fd < 0) return false;
  const bool ok = ::fsync(fd) == 0;
  ::close(fd);
  return ok;
}

}  // namespace

void sync_file(const std::string& path) {
  if (!sync_path(path, false))
    throw std::runtime_error(path + ": cannot sync to disk: " + std::strerror(errno));
}

void commit_file(const std::string& tmp, const std::string& path) {
  if (!sync_path(tmp, false)) {
    const std::string why = std::strerror(errno);
    std::remove(tmp.c_str());
    throw std::runtime_error(path + ": cannot sync '" + tmp + "' to disk: " + why);
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const std::string why = std::strerror(errno);
    std::remove(tmp.c_str());
    throw std::runtime_error(path + ": cannot rename '" + tmp + "' over it: " + why);
  }
  // The rename is durable once the folder's entry is: sync the folder too.
  std::filesystem::path dir = std::filesystem::path(path).parent_path();
  if (dir.empty()) dir = ".";
  if (!sync_path(dir.string(), true))
    throw std::runtime_error(path + ": cannot sync its folder '" + dir.string() + "' to disk: " + std::strerror(errno));
}

}  // namespace grevit::nn
