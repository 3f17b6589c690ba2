// Sequence generators and the sequence file format.
#include <gtest/gtest.h>

#include <cmath>

#include <sstream>

#include "bpp/sequences.h"
#include "tests/expect_error.h"

using namespace grevit::bpp;

namespace {

using grevit::test::contains;

std::string error_of(const std::string& text, const std::optional<Bin>& bin = {}) {
  std::istringstream in(text);
  try {
    read_sequences(in, "seqs.csv", bin);
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(Generators, CutSetsFillTheBinExactlyWithSidesInRange) {
  for (const Bin bin : {Bin{10, 10, 10}, Bin{9, 9, 9}, Bin{8, 8, 8}, Bin{7, 7, 7}, Bin{12, 8, 10}, Bin{4, 6, 8}}) {
    const int smax = max_block_side(bin);
    for (Dataset d : {Dataset::Cut1, Dataset::Cut2}) {
      for (uint64_t seed = 0; seed < 40; ++seed) {
        const auto pieces = generate_cut(bin, d, seed);
        long vol = 0;
        std::vector<int> cover(static_cast<size_t>(bin.volume()), 0);
        for (const auto& p : pieces) {
          for (int s : {p.dx, p.dy, p.dz}) {
            ASSERT_GE(s, 2);
            ASSERT_LE(s, smax);
          }
          vol += p.dx * p.dy * p.dz;
          for (int x = p.x; x < p.x + p.dx; ++x)
            for (int y = p.y; y < p.y + p.dy; ++y)
              for (int z = p.z; z < p.z + p.dz; ++z) cover[static_cast<size_t>((x * bin.Y + y) * bin.Z + z)]++;
        }
        ASSERT_EQ(vol, bin.volume());
        for (int c : cover) ASSERT_EQ(c, 1);  // a partition of the bin
        const auto seq = generate_sequence(d, bin, seed);
        ASSERT_EQ(seq.size(), pieces.size());
        for (size_t i = 0; i < seq.size(); ++i) ASSERT_EQ(seq[i], pieces[i].block());
      }
    }
  }
}

TEST(Generators, Cut1IsSortedByBottomZ) {
  for (uint64_t seed = 0; seed < 50; ++seed) {
    const auto pieces = generate_cut(Bin{10, 10, 10}, Dataset::Cut1, seed);
    for (size_t i = 1; i < pieces.size(); ++i) ASSERT_LE(pieces[i - 1].z, pieces[i].z);
  }
}

TEST(Generators, Cut2OrderIsStackable) {
  // Each piece, in emission order, can be placed at its cut position given the previous ones: every
  // cell under it is filled exactly to its bottom z, and the environment accepts the placement.
  for (const Bin bin : {Bin{10, 10, 10}, Bin{7, 9, 8}}) {
    for (uint64_t seed = 0; seed < 50; ++seed) {
      const auto pieces = generate_cut(bin, Dataset::Cut2, seed);
      Environment env(bin, 2);
      std::vector<Block> seq;
      for (const auto& p : pieces) seq.push_back(p.block());
      env.reset(seq);
      for (const auto& p : pieces) {
        ASSERT_FALSE(env.done());
        for (int x = p.x; x < p.x + p.dx; ++x)
          for (int y = p.y; y < p.y + p.dy; ++y) ASSERT_EQ(env.state().height(x, y), p.z);
        // o0 is the emitted block; the cut orientation is o1 when x and y were swapped (o0 if equal).
        const int o = (p.swapped && p.dx != p.dy) ? 1 : 0;
        env.step(encode_action(bin, o, p.x, p.y));
      }
      EXPECT_DOUBLE_EQ(env.ratio(), 1.0);
    }
  }
}

TEST(Generators, RandomSequences) {
  const Bin bin{10, 10, 10};
  const auto seq = generate_random(bin, 3);
  EXPECT_EQ(seq.size(), 125u);
  EXPECT_EQ(random_sequence_length(Bin{9, 9, 9}), 92);
  std::vector<int> seen(6, 0);
  for (const auto& b : seq) {
    for (int s : {b.x, b.y, b.z}) {
      ASSERT_GE(s, 2);
      ASSERT_LE(s, 5);
      seen[static_cast<size_t>(s)]++;
    }
  }
  for (int s = 2; s <= 5; ++s) EXPECT_GT(seen[static_cast<size_t>(s)], 50);
}

TEST(Generators, DeterministicPerSeed) {
  const Bin bin{10, 10, 10};
  for (Dataset d : {Dataset::Random, Dataset::Cut1, Dataset::Cut2}) {
    EXPECT_EQ(generate_sequences(d, bin, 5, 42), generate_sequences(d, bin, 5, 42));
    EXPECT_NE(generate_sequences(d, bin, 5, 42), generate_sequences(d, bin, 5, 43));
    const auto set = generate_sequences(d, bin, 5, 42);
    EXPECT_NE(set[0], set[1]);
    EXPECT_EQ(generate_sequences(d, bin, 2, 42)[1], set[1]);  // prefixes regenerate alone
  }
}

TEST(Generators, BadBinsAndNames) {
  try {
    generate_random(Bin{3, 10, 10}, 1);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_TRUE(contains(e.what(), "3x10x10"));
    EXPECT_TRUE(contains(e.what(), "at least 4"));
  }
  EXPECT_THROW(generate_cut(Bin{5, 5, 5}, Dataset::Cut1, 1), InputError);  // max side 2, odd sides
  EXPECT_NO_THROW(generate_cut(Bin{4, 6, 8}, Dataset::Cut1, 1));
  try {
    parse_dataset("cut3");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_TRUE(contains(e.what(), "'cut3'"));
    EXPECT_TRUE(contains(e.what(), "random, cut1, cut2"));
  }
  EXPECT_EQ(parse_dataset("cut2"), Dataset::Cut2);
}

TEST(SequenceFile, RoundTrip) {
  const auto set = generate_sequences(Dataset::Cut2, Bin{8, 8, 8}, 7, 9);
  std::stringstream ss;
  write_sequences(ss, set);
  EXPECT_EQ(ss.str().rfind("sequence,x,y,z\n0,", 0), 0u);
  EXPECT_EQ(read_sequences(ss, "mem", Bin{8, 8, 8}), set);
  const std::string path = std::string(GREVIT_BINARY_DIR) + "/test_bpp_roundtrip.csv";
  write_sequences_file(path, set);
  EXPECT_EQ(read_sequences_file(path), set);
  std::istringstream crlf("sequence,x,y,z\r\n0,2,3,4\r\n0,5,5,5\r\n1,2,2,2\r\n");
  EXPECT_EQ(read_sequences(crlf, "crlf"), (SequenceSet{{{2, 3, 4}, {5, 5, 5}}, {{2, 2, 2}}}));
}

TEST(SequenceFile, ErrorsNameFileLineAndExpectation) {
  std::string e = error_of("seq,x,y,z\n0,2,2,2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:1")) << e;
  EXPECT_TRUE(contains(e, "expected 'sequence,x,y,z'")) << e;

  e = error_of("");
  EXPECT_TRUE(contains(e, "seqs.csv:1")) << e;
  EXPECT_TRUE(contains(e, "empty file")) << e;

  e = error_of("sequence,x,y,z\n0,2,2,2\n0,2,2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:3")) << e;
  EXPECT_TRUE(contains(e, "3 fields: expected 4")) << e;

  e = error_of("sequence,x,y,z\n0,2,2,2\n0,2,x,2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:3")) << e;
  EXPECT_TRUE(contains(e, "y = 'x'")) << e;
  EXPECT_TRUE(contains(e, "positive integer")) << e;

  e = error_of("sequence,x,y,z\n0,2,2,-2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:2")) << e;
  EXPECT_TRUE(contains(e, "z = '-2'")) << e;

  e = error_of("sequence,x,y,z\n0,2,0,2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:2")) << e;
  EXPECT_TRUE(contains(e, "y = 0: expected a block side in 1..255")) << e;

  e = error_of("sequence,x,y,z\n0,2,2,2.5\n");
  EXPECT_TRUE(contains(e, "z = '2.5'")) << e;

  e = error_of("sequence,x,y,z\n1,2,2,2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:2")) << e;
  EXPECT_TRUE(contains(e, "sequence id 1: expected 0")) << e;

  e = error_of("sequence,x,y,z\n0,2,2,2\n2,2,2,2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:3")) << e;
  EXPECT_TRUE(contains(e, "sequence id 2: expected 0 or 1")) << e;
  EXPECT_TRUE(contains(e, "contiguous and non-decreasing")) << e;

  e = error_of("sequence,x,y,z\n0,2,2,2\n1,2,2,2\n0,2,2,2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:4")) << e;
  EXPECT_TRUE(contains(e, "sequence id 0: expected 1 or 2")) << e;

  e = error_of("sequence,x,y,z\n0,2,2,2\n0,11,2,2\n", Bin{10, 10, 10});
  EXPECT_TRUE(contains(e, "seqs.csv:3")) << e;
  EXPECT_TRUE(contains(e, "block 11x2x2 does not fit the bin 10x10x10")) << e;
  EXPECT_EQ(error_of("sequence,x,y,z\n0,2,2,9\n", Bin{10, 9, 3}), "");  // fits when rotated

  e = error_of("sequence,x,y,z\n");
  EXPECT_TRUE(contains(e, "no blocks")) << e;

  try {
    read_sequences_file("/nonexistent/dir/file.csv");
    FAIL();
  } catch (const InputError& ex) {
    EXPECT_TRUE(contains(ex.what(), "/nonexistent/dir/file.csv: cannot open"));
  }
}

TEST(SequenceFile, OnlyAUtf8ByteOrderMarkIsStripped) {
  // EF BB BF before the header is a byte order mark; other bytes starting with EF are not.
  EXPECT_EQ(error_of("\xEF\xBB\xBFsequence,x,y,z\n0,2,2,2\n"), "");
  const std::string e = error_of("\xEF\x41\x42sequence,x,y,z\n0,2,2,2\n");
  EXPECT_TRUE(contains(e, "seqs.csv:1")) << e;
  EXPECT_TRUE(contains(e, "expected 'sequence,x,y,z'")) << e;
  // "\xEFse" + "quence,x,y,z" would read as the header if any 3 bytes after 0xEF were dropped.
  EXPECT_NE(error_of("\xEFseqsequence,x,y,z\n0,2,2,2\n"), "");
}

TEST(SequenceFile, ADirectoryIsRefusedAsSuch) {
  try {
    read_sequences_file("/tmp");
    FAIL() << "a directory was read as a sequence file";
  } catch (const InputError& ex) {
    EXPECT_TRUE(contains(ex.what(), "/tmp: is a directory")) << ex.what();
  }
}

// write_sequences writes only what read_sequences reads back: densities round-trip exactly (and
// the column appears only when one is not 1), and a block the reader would refuse is refused
// before anything is written, naming the sequence and block.
TEST(SequenceFile, WritesOnlyWhatItReadsBackDensitiesIncluded) {
  const SequenceSet with = {{{1, 2, 3, 0.1}, {255, 1, 1, 1.0}}, {{2, 2, 2, 1.0 / 3}}};
  std::stringstream ss;
  write_sequences(ss, with);
  EXPECT_EQ(ss.str().substr(0, ss.str().find('\n')), "sequence,x,y,z,density");
  EXPECT_EQ(read_sequences(ss, "mem"), with);  // the shortest text of each double reads back exactly
  std::stringstream plain;
  write_sequences(plain, {{{1, 2, 3}}});
  EXPECT_EQ(plain.str(), "sequence,x,y,z\n0,1,2,3\n");
  for (const auto& [set, says] : std::vector<std::pair<SequenceSet, std::string>>{
           {{{{0, 2, 2}}}, "sequence 0, block 0: x = 0"},
           {{{{2, 2, 2}}, {{2, 256, 2}}}, "sequence 1, block 0: y = 256"},
           {{{{2, 2, 2}, {2, 2, 2, std::nan("")}}}, "sequence 0, block 1: density = nan"},
           {{{{2, 2, 2, -1}}}, "density = -1"},
           {{{{2, 2, 2}}, {}}, "sequence 1 is empty"}}) {
    std::stringstream out;
    try {
      write_sequences(out, set);
      ADD_FAILURE() << says;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(says), std::string::npos) << e.what();
    }
    EXPECT_TRUE(out.str().empty()) << says;  // nothing written
  }
}
