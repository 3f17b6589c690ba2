#include "journal.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include "bpp/error.h"

namespace grevit::service {

namespace {

uint32_t checksum(const std::string& payload) {
  return static_cast<uint32_t>(
      crc32(0L, reinterpret_cast<const Bytef*>(payload.data()), static_cast<uInt>(payload.size())));
}

std::string hex8(uint32_t v) {
  char buf[9];
  std::snprintf(buf, sizeof buf, "%08x", v);
  return buf;
}

std::string system_error(const std::string& what, const std::string& path) {
  return path + ": " + what + ": " + std::strerror(errno);
}

// The record of one line (without its newline), or a null json when the line is not a whole,
// checked record.
nlohmann::json parse_line(const std::string& line) {
  if (line.size() < 10 || line[8] != ' ') return nullptr;
  const std::string payload = line.substr(9);
  if (hex8(checksum(payload)) != line.substr(0, 8)) return nullptr;
  nlohmann::json record = nlohmann::json::parse(payload, nullptr, /*allow_exceptions=*/false);
  if (!record.is_object()) return nullptr;
  return record;
}

}  // namespace

std::string journal_line(const nlohmann::json& record) {
  const std::string payload = record.dump();
  return hex8(checksum(payload)) + ' ' + payload + '\n';
}

JournalContents read_journal(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw bpp::InputError(path + ": cannot open the journal for reading");
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string text = ss.str();
  JournalContents out;
  size_t pos = 0;
  int line_no = 0;
  while (pos < text.size()) {
    ++line_no;
    const size_t nl = text.find('\n', pos);
    nlohmann::json record = nl == std::string::npos ? nlohmann::json(nullptr) : parse_line(text.substr(pos, nl - pos));
    if (record.is_null()) {
      if (nl == std::string::npos || nl + 1 == text.size()) {
        out.torn_tail = true;  // the last line: an append that a crash cut short
        return out;
      }
      throw bpp::InputError(path + ":" + std::to_string(line_no) +
                            ": damaged journal line (checksum or format wrong) followed by more records");
    }
    out.records.push_back(std::move(record));
    pos = nl + 1;
    out.valid_bytes = pos;
  }
  return out;
}

JournalWriter::JournalWriter(const std::string& path, size_t keep_bytes)
    : path_(path), name_(std::filesystem::path(path).filename().string()) {
  open(O_CREAT, keep_bytes);
}

JournalWriter::JournalWriter(const std::string& path, CreateNew)
    : path_(path), name_(std::filesystem::path(path).filename().string()) {
  open(O_CREAT | O_EXCL, static_cast<size_t>(-1));
}

void JournalWriter::open(int flags, size_t keep_bytes) {
  fd_ = ::open(path_.c_str(), O_WRONLY | O_APPEND | O_CLOEXEC | flags, 0644);
  if (fd_ < 0) throw std::runtime_error(system_error("cannot open the journal", name_));
  struct stat st {};
  if (::fstat(fd_, &st) != 0 || !S_ISREG(st.st_mode)) {
    const std::string msg = system_error("cannot stat the journal (or not a regular file)", name_);
    ::close(fd_);
    throw std::runtime_error(msg);
  }
  size_ = static_cast<size_t>(st.st_size);
  if (size_ > keep_bytes) {
    if (::ftruncate(fd_, static_cast<off_t>(keep_bytes)) != 0 || ::fsync(fd_) != 0) {
      const std::string msg = system_error("cannot cut the torn tail of the journal", name_);
      ::close(fd_);
      throw std::runtime_error(msg);
    }
    size_ = keep_bytes;
  }
}

JournalWriter::~JournalWriter() {
  if (fd_ >= 0) ::close(fd_);
}

void JournalWriter::append(const nlohmann::json& record) {
  if (broken_) throw std::runtime_error(name_ + ": the journal could not be repaired after a failed append");
  const std::string line = journal_line(record);
  size_t written = 0;
  while (written < line.size()) {
    const ssize_t n = ::write(fd_, line.data() + written, line.size() - written);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const std::string msg = system_error("cannot append to the journal", name_);
      // Cut the partial line off again, so that later appends do not follow a damaged one.
      if (::ftruncate(fd_, static_cast<off_t>(size_)) != 0) broken_ = true;
      throw std::runtime_error(msg);
    }
    written += static_cast<size_t>(n);
  }
  if (::fdatasync(fd_) != 0) {
    const std::string msg = system_error("cannot sync the journal", name_);
    if (::ftruncate(fd_, static_cast<off_t>(size_)) != 0) broken_ = true;
    throw std::runtime_error(msg);
  }
  size_ += line.size();
}

void sync_directory(int dir_fd) {
  if (::fsync(dir_fd) != 0) throw std::runtime_error(system_error("cannot sync", "the journal folder"));
}

}  // namespace grevit::service
