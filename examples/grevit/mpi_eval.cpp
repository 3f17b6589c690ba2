#include "mpi_eval.h"

#include <cstring>
#include <iostream>
#include <stdexcept>
#include <streambuf>
#include <string>

#include "flags.h"
#include "parallel/world.h"

namespace grevit::cli {

namespace {

// A stream buffer that drops what it is given.
class DiscardingBuffer : public std::streambuf {
 protected:
  int overflow(int c) override { return traits_type::not_eof(c); }
  std::streamsize xsputn(const char*, std::streamsize n) override { return n; }
};

template <class T>
void put(std::string& out, const T& v) {
  out.append(reinterpret_cast<const char*>(&v), sizeof v);
}

template <class T>
T take(const std::string& in, size_t& pos) {
  if (pos + sizeof(T) > in.size()) throw std::runtime_error("grevit eval: a rank's results were cut short");
  T v;
  std::memcpy(&v, in.data() + pos, sizeof v);
  pos += sizeof v;
  return v;
}

}  // namespace

int run_on_every_rank(const std::function<int()>& body) {
  const parallel::World& w = parallel::world();
  if (w.size == 1) return body();
  DiscardingBuffer discard;
  std::streambuf* const saved = w.rank == 0 ? nullptr : std::cout.rdbuf(&discard);
  const int rc = run_reporting_errors(body);
  if (saved) std::cout.rdbuf(saved);
  if (rc != 0) {
    std::cerr << "error: rank " << w.rank << " of " << w.size << " failed (exit code " << rc
              << "); stopping every rank of the job\n"
              << std::flush;
    parallel::abort_job(rc);
  }
  return 0;
}

bpp::SequenceSet this_ranks_share(const bpp::SequenceSet& set) {
  const parallel::World& w = parallel::world();
  const parallel::Share s = parallel::share_of(set.size(), w.rank, w.size);
  return bpp::SequenceSet(set.begin() + static_cast<std::ptrdiff_t>(s.begin),
                          set.begin() + static_cast<std::ptrdiff_t>(s.end));
}

std::vector<bpp::EpisodeResult> gather_episodes(const std::vector<bpp::EpisodeResult>& mine, size_t n) {
  const parallel::World& w = parallel::world();
  if (w.size == 1) return mine;
  // Each episode: its ratio's 8 bytes, its placement count, every placement's eight ints.
  std::string bytes;
  for (const auto& e : mine) {
    put(bytes, e.ratio);
    put(bytes, static_cast<uint64_t>(e.placements.size()));
    for (const auto& p : e.placements)
      for (int v : {p.x, p.y, p.z, p.dx, p.dy, p.dz, p.orientation, p.action}) put(bytes, static_cast<int32_t>(v));
  }
  const std::vector<std::string> parts = parallel::gather_to_root(bytes);
  if (w.rank != 0) return {};
  std::vector<bpp::EpisodeResult> all;
  all.reserve(n);
  for (int r = 0; r < w.size; ++r) {
    const std::string& in = parts[static_cast<size_t>(r)];
    const size_t expected = parallel::share_of(n, r, w.size).size();
    size_t pos = 0;
    for (size_t k = 0; k < expected; ++k) {
      bpp::EpisodeResult e;
      e.ratio = take<double>(in, pos);
      const auto count = take<uint64_t>(in, pos);
      for (uint64_t i = 0; i < count; ++i) {
        bpp::Placement p;
        for (int* field : {&p.x, &p.y, &p.z, &p.dx, &p.dy, &p.dz, &p.orientation, &p.action}) *field = take<int32_t>(in, pos);
        e.placements.push_back(p);
      }
      all.push_back(std::move(e));
    }
    if (pos != in.size())
      throw std::runtime_error("grevit eval: rank " + std::to_string(r) + " sent results for more than its " +
                               std::to_string(expected) + " sequences");
  }
  return all;
}

}  // namespace grevit::cli
