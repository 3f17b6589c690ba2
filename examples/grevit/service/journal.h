// The service's journal: one append-only file per bin, one JSON record per line, each line
// carrying a CRC-32 of its payload, so that a write cut short by a crash is detected on reading
// and dropped, never misread.
//
// Line format: "<crc32 of payload, 8 lowercase hex digits> <payload>\n", the payload a JSON object
// without newlines (nlohmann::json::dump() escapes every control character).
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace grevit::service {

// The journal line of a record (with its checksum and newline).
std::string journal_line(const nlohmann::json& record);

struct JournalContents {
  std::vector<nlohmann::json> records;
  size_t valid_bytes = 0;   // length of the prefix made of whole, checked lines
  bool torn_tail = false;   // the file ended in a partial or failing line (dropped)
};

// Reads a journal. Only the last line may be bad (a torn append: no newline, wrong checksum or not
// JSON): it is dropped and reported in torn_tail. A bad line followed by a good one is not a torn
// write but damage: throws bpp::InputError naming the file and line.
JournalContents read_journal(const std::string& path);

// Appends records to one journal file; every append is written and fsync'ed before it returns.
// Its errors name the file without its folder: they may be answered to a client, which has no
// business learning the server's paths.
class JournalWriter {
 public:
  struct CreateNew {};
  static constexpr CreateNew kCreateNew{};

  // Opens (creating if needed) `path` for appending, first cutting it to `keep_bytes` when it is
  // longer (a torn tail). Throws std::runtime_error naming the file.
  explicit JournalWriter(const std::string& path, size_t keep_bytes = static_cast<size_t>(-1));
  // Creates `path`, which must not exist yet (a new bin never appends to a file left behind).
  JournalWriter(const std::string& path, CreateNew);
  ~JournalWriter();
  JournalWriter(const JournalWriter&) = delete;
  JournalWriter& operator=(const JournalWriter&) = delete;

  // Writes the record's line and fsyncs the file; throws std::runtime_error when either fails.
  void append(const nlohmann::json& record);
  const std::string& path() const { return path_; }

 private:
  void open(int flags, size_t keep_bytes);

  std::string path_;
  std::string name_;  // the file name, for messages
  int fd_ = -1;
  size_t size_ = 0;      // bytes of whole records in the file
  bool broken_ = false;  // a failed append could not be cut off again: refuse further appends
};

// fsyncs an open directory, so that files created or removed in it survive a crash.
void sync_directory(int dir_fd);

}  // namespace grevit::service
