// bpp/render: the isometric pictures (projection, painter's order, pixels), the placements file
// reader, grevit render's PNG and errors, and grevit view's page in a real headless browser.
#include <gtest/gtest.h>
#include <stb_image.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <tuple>
#include <vector>

#include "bpp/heuristics.h"
#include "bpp/placements_file.h"
#include "bpp/policy.h"
#include "bpp/render/bin_view.h"
#include "bpp/sequences.h"

namespace fs = std::filesystem;
using namespace grevit;

namespace {

const std::string kGrevit = std::string(GREVIT_BINARY_DIR) + "/examples/grevit";
const std::string kSource = GREVIT_SOURCE_DIR;

fs::path scratch_dir() {
  const fs::path d = fs::path(GREVIT_BINARY_DIR) / ("test_render_" + std::to_string(getpid()));
  fs::create_directories(d);
  return d;
}
std::string tmp(const std::string& name) { return (scratch_dir() / name).string(); }

struct CmdResult {
  int code;
  std::string out;
};
CmdResult run(const std::string& cmd) {
  const std::string out_file = tmp("command_output.txt");
  const int status = std::system((cmd + " > " + out_file + " 2>&1").c_str());
  std::ifstream in(out_file);
  std::stringstream ss;
  ss << in.rdbuf();
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, ss.str()};
}

void write_file(const std::string& path, const std::string& text) {
  std::ofstream out(path);
  out << text;
}

render::Image read_png(const std::string& path) {
  int w = 0, h = 0, channels = 0;
  unsigned char* data = stbi_load(path.c_str(), &w, &h, &channels, 3);
  render::Image img;
  if (!data) return img;
  img.width = w;
  img.height = h;
  img.rgb.assign(data, data + static_cast<size_t>(w) * static_cast<size_t>(h) * 3);
  stbi_image_free(data);
  return img;
}

render::Rgb pixel(const render::Image& img, render::Point p) {
  return img.at(static_cast<int>(p.x), static_cast<int>(p.y));
}

::testing::AssertionResult near(render::Rgb a, render::Rgb b, int tolerance = 2) {
  if (std::abs(a.r - b.r) <= tolerance && std::abs(a.g - b.g) <= tolerance && std::abs(a.b - b.b) <= tolerance)
    return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "(" << int(a.r) << "," << int(a.g) << "," << int(a.b) << ") vs (" << int(b.r)
                                       << "," << int(b.g) << "," << int(b.b) << ")";
}

bool saturated(render::Rgb c) {
  return std::max({c.r, c.g, c.b}) - std::min({c.r, c.g, c.b}) > 30;
}

bpp::Placement box(int x, int y, int z, int dx, int dy, int dz) {
  bpp::Placement p;
  p.x = x, p.y = y, p.z = z, p.dx = dx, p.dy = dy, p.dz = dz;
  return p;
}

// One 3x2x4 block at (2, 3, 0) in a 10x10x10 bin, as a sequence file and a placements file.
const bpp::Placement kOneBlock = box(2, 3, 0, 3, 2, 4);
void write_one_block_files(const std::string& seqs, const std::string& placements) {
  write_file(seqs, "sequence,x,y,z\n0,2,3,4\n0,5,5,5\n");  // arrives as 2x3x4, placed turned as 3x2x4
  write_file(placements, "sequence,step,x,y,z,dx,dy,dz\n0,0,2,3,0,3,2,4\n");
}

#define REQUIRE_GREVIT() \
  if (!fs::exists(kGrevit)) GTEST_SKIP() << kGrevit << " not built"

}  // namespace

TEST(Projection, FitsTheBinInItsRectangleAndLooksFromPlusXPlusY) {
  const bpp::Bin bin{10, 8, 6};
  const render::IsoProjection iso = render::fit_projection(bin, 20, 30, 400, 300);
  double left = 1e9, right = -1e9, top = 1e9, bottom = -1e9;
  for (int x : {0, bin.X})
    for (int y : {0, bin.Y})
      for (int z : {0, bin.Z}) {
        const render::Point p = iso(x, y, z);
        left = std::min(left, p.x), right = std::max(right, p.x), top = std::min(top, p.y), bottom = std::max(bottom, p.y);
      }
  EXPECT_GE(left, 20 - 1e-9);
  EXPECT_LE(right, 420 + 1e-9);
  EXPECT_GE(top, 30 - 1e-9);
  EXPECT_LE(bottom, 330 + 1e-9);
  EXPECT_TRUE(std::abs(right - left - 400) < 1e-6 || std::abs(bottom - top - 300) < 1e-6);  // fills one side
  // x runs down-right, y down-left, z up.
  EXPECT_GT(iso(1, 0, 0).x, iso(0, 0, 0).x);
  EXPECT_GT(iso(1, 0, 0).y, iso(0, 0, 0).y);
  EXPECT_LT(iso(0, 1, 0).x, iso(0, 0, 0).x);
  EXPECT_LT(iso(0, 0, 1).y, iso(0, 0, 0).y);
}

TEST(PainterOrder, PaintsEveryBoxAfterTheBoxesItHides) {
  // Behind along x, along y, below: in each pair the first must be painted first.
  EXPECT_EQ(render::painter_order({box(2, 0, 0, 2, 2, 2), box(0, 0, 0, 2, 2, 2)}), (std::vector<size_t>{1, 0}));
  EXPECT_EQ(render::painter_order({box(0, 2, 0, 2, 2, 2), box(0, 0, 0, 2, 2, 2)}), (std::vector<size_t>{1, 0}));
  EXPECT_EQ(render::painter_order({box(0, 0, 3, 2, 2, 2), box(0, 0, 0, 2, 2, 3)}), (std::vector<size_t>{1, 0}));
  // A plate lying over a small block: the small block is painted first although the plate's min
  // corner is nearer the back corner (so sorting by x + y + z alone would get it wrong).
  EXPECT_EQ(render::painter_order({box(3, 3, 0, 1, 1, 1), box(0, 0, 1, 5, 5, 1)}), (std::vector<size_t>{0, 1}));

  // HM's packings of 20 Random sequences: whenever one box lies wholly behind another along an
  // axis, and their pictures overlap, it is painted first.
  const bpp::Bin bin{10, 10, 10};
  const auto sequences = bpp::generate_sequences(bpp::Dataset::Random, bin, 20, 77);
  auto policy = bpp::make_heuristic("hm");
  for (const auto& seq : sequences) {
    const auto placements = bpp::run_episode(*policy, bin, seq, 6).placements;
    const auto paint = render::painter_order(placements);
    std::vector<size_t> rank(paint.size());
    for (size_t i = 0; i < paint.size(); ++i) rank[paint[i]] = i;
    for (size_t a = 0; a < placements.size(); ++a)
      for (size_t b = 0; b < placements.size(); ++b) {
        const auto &p = placements[a], &q = placements[b];
        // a may hide part of b when b lies wholly behind a along an axis and their pictures overlap.
        const bool a_in_front = q.x + q.dx <= p.x || q.y + q.dy <= p.y || q.z + q.dz <= p.z;
        if (!a_in_front) continue;
        // Pictures overlap iff the ranges of x - y, x - z, y - z overlap.
        auto overlap = [](int alo, int ahi, int blo, int bhi) { return alo < bhi && blo < ahi; };
        const bool pictures_overlap =
            overlap(p.x - (p.y + p.dy), p.x + p.dx - p.y, q.x - (q.y + q.dy), q.x + q.dx - q.y) &&
            overlap(p.x - (p.z + p.dz), p.x + p.dx - p.z, q.x - (q.z + q.dz), q.x + q.dx - q.z) &&
            overlap(p.y - (p.z + p.dz), p.y + p.dy - p.z, q.y - (q.z + q.dz), q.y + q.dy - q.z);
        if (pictures_overlap) {
          EXPECT_LT(rank[b], rank[a]) << "box " << b << " must be painted before box " << a;
        }
      }
  }
}

TEST(BinPicture, OneBlockLandsWhereTheProjectionSays) {
  const bpp::Bin bin{10, 10, 10};
  render::BinPicture pic;
  pic.bin = bin;
  pic.placed = {kOneBlock};
  pic.colour_steps = 1;
  pic.heights = bpp::State(bin);
  bpp::apply_placement(pic.heights, bpp::Dims{3, 2, 4}, 2, 3);
  render::RasterCanvas canvas(render::kPanelWidth, render::kPanelHeight, render::kBackground);
  render::draw_bin(canvas, pic, 0, 0);
  const render::Image img = canvas.image();
  const render::PanelLayout l = render::panel_layout(bin, 0, 0);
  const render::Rgb colour = render::step_colour(0, 1);
  // Points on the three visible faces: top (z = 4), +x (x = 5), +y (y = 5). (The top point is off
  // the centre, which lies under the picture of the bin's front top edge, drawn over the blocks.)
  EXPECT_TRUE(near(pixel(img, l.iso(3, 3.5, 4)), render::face_colour(colour, render::Face::Top)));
  EXPECT_TRUE(near(pixel(img, l.iso(5, 4, 2)), render::face_colour(colour, render::Face::PlusX)));
  EXPECT_TRUE(near(pixel(img, l.iso(3.5, 5, 2)), render::face_colour(colour, render::Face::PlusY)));
  // Just outside the block, in front of each face: the floor, no block colour.
  EXPECT_FALSE(saturated(pixel(img, l.iso(5.5, 4, 0))));
  EXPECT_FALSE(saturated(pixel(img, l.iso(3.5, 5.5, 0))));
  EXPECT_FALSE(saturated(pixel(img, l.iso(8.5, 8.5, 0))));
  // The heightmap: the block's cells are darker than the empty ones (sampled off the cell labels).
  auto map_pixel = [&](int x, int y) {
    return pixel(img, {l.map_left + x * l.map_cell + 2.5, l.map_top + y * l.map_cell + 2.5});
  };
  EXPECT_LT(map_pixel(3, 4).r + 40, map_pixel(7, 7).r);
  EXPECT_TRUE(near(map_pixel(2, 3), map_pixel(4, 4)));
  EXPECT_TRUE(near(map_pixel(0, 0), map_pixel(9, 9)));
  // Only the block is saturated in the 3D view: nothing coloured far from it.
  int coloured = 0;
  for (int y = 60; y < render::kPanelHeight; ++y)
    for (int x = 0; x < 440; ++x) coloured += saturated(img.at(x, y));
  const double face_pixels = (3 * 2 + 3 * 4 + 2 * 4) * l.iso.scale * l.iso.scale * 0.866;  // the three faces' area
  EXPECT_GT(coloured, 0.8 * face_pixels);
  EXPECT_LT(coloured, 1.05 * face_pixels);
}

TEST(PlacementsFile, ReadsWhatEvalWritesAndRejectsBadRows) {
  std::istringstream good("sequence,step,x,y,z,dx,dy,dz\n0,0,0,0,0,2,3,4\n0,1,2,0,0,2,2,2\n2,0,0,0,0,5,5,5\n");
  const bpp::PlacementSet set = bpp::read_placements(good, "good.csv");
  ASSERT_EQ(set.size(), 2u);
  EXPECT_EQ(set.at(0).size(), 2u);
  EXPECT_EQ(set.at(0)[1].x, 2);
  EXPECT_EQ(set.at(2)[0].dz, 5);
  auto error_of = [](const std::string& text) {
    std::istringstream in(text);
    try {
      bpp::read_placements(in, "bad.csv");
    } catch (const bpp::InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(error_of("sequence,x,y,z\n").find("bad.csv:1: header"), std::string::npos);
  EXPECT_NE(error_of("sequence,step,x,y,z,dx,dy,dz\n0,0,0,0,0,2,3\n").find("bad.csv:2:"), std::string::npos);
  EXPECT_NE(error_of("sequence,step,x,y,z,dx,dy,dz\n0,0,0,0,a,2,3,4\n").find("z = 'a'"), std::string::npos);
  EXPECT_NE(error_of("sequence,step,x,y,z,dx,dy,dz\n0,1,0,0,0,2,3,4\n").find("expected step 0"), std::string::npos);
  EXPECT_NE(error_of("sequence,step,x,y,z,dx,dy,dz\n1,0,0,0,0,2,3,4\n0,0,0,0,0,2,2,2\n").find("non-decreasing"),
            std::string::npos);
  EXPECT_NE(error_of("sequence,step,x,y,z,dx,dy,dz\n0,0,0,0,0,0,3,4\n").find("dx = 0"), std::string::npos);

  // Replay checks every placement against its block and the bin.
  const bpp::Bin bin{10, 10, 10};
  const std::vector<bpp::Block> blocks{{2, 3, 4}, {2, 2, 2}};
  auto replay_error = [&](const std::vector<bpp::Placement>& pl) {
    try {
      bpp::replay_placements(bin, blocks, pl, "p.csv", 0);
    } catch (const bpp::InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_EQ(replay_error({box(0, 0, 0, 3, 4, 2), box(0, 0, 2, 2, 2, 2)}), "no error");
  EXPECT_NE(replay_error({box(0, 0, 0, 3, 3, 2)}).find("not an orientation of its block 2x3x4"), std::string::npos);
  EXPECT_NE(replay_error({box(8, 0, 0, 3, 4, 2)}).find("outside the bin"), std::string::npos);
  EXPECT_NE(replay_error({box(0, 0, 1, 3, 4, 2)}).find("would rest there, not at z = 1"), std::string::npos);
  EXPECT_NE(replay_error({box(0, 0, 0, 2, 3, 4), box(1, 2, 4, 2, 2, 2)}).find("unstable"), std::string::npos);
  EXPECT_NE(replay_error({box(0, 0, 0, 3, 4, 2), box(0, 0, 2, 2, 2, 2), box(0, 0, 4, 2, 2, 2)}).find("only 2 blocks"),
            std::string::npos);
  // After 1 of 2 placements the heightmap holds only the first.
  const bpp::State after_one =
      bpp::replay_placements(bin, blocks, {box(0, 0, 0, 3, 4, 2), box(0, 0, 2, 2, 2, 2)}, "p.csv", 0, 1);
  EXPECT_EQ(after_one.height(0, 0), 2);
  EXPECT_EQ(after_one.height(2, 3), 2);
  EXPECT_EQ(after_one.height(3, 0), 0);
}

TEST(RenderCli, OneBlockPngDecodesToTheFigureSizeWithTheBlockWhereTheProjectionSays) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("one.csv"), pl = tmp("one_pl.csv"), png = tmp("one.png"), empty = tmp("empty.png");
  write_one_block_files(seqs, pl);
  CmdResult r = run(kGrevit + " render --sequences " + seqs + " --placements " + pl + " --bin 10,10,10 --out " + png);
  ASSERT_EQ(r.code, 0) << r.out;
  r = run(kGrevit + " render --sequences " + seqs + " --placements " + pl + " --bin 10,10,10 --step 0 --out " + empty);
  ASSERT_EQ(r.code, 0) << r.out;
  const render::Image img = read_png(png), before = read_png(empty);
  const render::FigureSize size = render::figure_size(1, 1);
  ASSERT_EQ(img.width, size.width);
  ASSERT_EQ(img.height, size.height);
  ASSERT_EQ(before.width, size.width);
  const render::PanelLayout l = render::panel_layout({10, 10, 10}, 0, 0);
  const render::Rgb colour = render::step_colour(0, 1);
  EXPECT_TRUE(near(pixel(img, l.iso(3, 3.5, 4)), render::face_colour(colour, render::Face::Top)));
  EXPECT_TRUE(near(pixel(img, l.iso(5, 4, 2)), render::face_colour(colour, render::Face::PlusX)));
  // Step 0 shows the empty bin (the block only as a red outline): the block's faces are not there.
  EXPECT_FALSE(saturated(pixel(before, l.iso(3, 3.5, 4))));
  EXPECT_FALSE(saturated(pixel(before, l.iso(5, 4, 2))));
  // Far from the block the two pictures are the same.
  EXPECT_EQ(pixel(img, l.iso(8.5, 8.5, 0)), pixel(before, l.iso(8.5, 8.5, 0)));
  EXPECT_EQ(pixel(img, l.iso(0.5, 9.5, 0)), pixel(before, l.iso(0.5, 9.5, 0)));
}

TEST(RenderCli, HmPackingsDifferFromTheBlankCanvasWhereBlocksAreAndSvgToo) {
  REQUIRE_GREVIT();
  const std::string seqs = kSource + "/data/cut2_10x10x10.csv", pl = tmp("hm.csv");
  ASSERT_EQ(run(kGrevit + " eval --policy hm --sequences " + seqs + " --bin 10,10,10 --count 4 --placements " + pl).code, 0);
  const std::string png = tmp("grid.png"), svg = tmp("grid.svg");
  CmdResult r = run(kGrevit + " render --sequences " + seqs + " --compare " + pl + "," + pl +
                    " --labels hm,again --bin 10,10,10 --sequence-ids 1,3 --out " + png);
  ASSERT_EQ(r.code, 0) << r.out;
  const render::Image img = read_png(png);
  const render::FigureSize size = render::figure_size(4, 2);  // two sequences x two runs
  ASSERT_EQ(img.width, size.width);
  ASSERT_EQ(img.height, size.height);
  const bpp::PlacementSet set = bpp::read_placements_file(pl);
  int covered = 0, total = 0;
  for (int row = 0; row < 2; ++row)
    for (int col = 0; col < 2; ++col) {
      const render::PanelLayout l = render::panel_layout({10, 10, 10}, col * render::kPanelWidth, row * render::kPanelHeight);
      for (const auto& p : set.at(row == 0 ? 1 : 3)) {
        ++total;
        covered += saturated(pixel(img, l.iso(p.x + p.dx / 2.0, p.y + p.dy / 2.0, p.z + p.dz)));
      }
      // Above the bin's back top corner: the background.
      EXPECT_EQ(pixel(img, {l.iso.origin_x, l.iso.origin_y - 10 * l.iso.scale - 6}), render::kBackground);
    }
  // Every block's top centre is covered by some block (a few may sit on another block's edge line).
  EXPECT_GE(covered, total * 9 / 10) << covered << " of " << total;
  r = run(kGrevit + " render --sequences " + seqs + " --placements " + pl + " --bin 10,10,10 --sequence-ids 0 --out " + svg);
  ASSERT_EQ(r.code, 0) << r.out;
  std::ifstream in(svg);
  std::stringstream text;
  text << in.rdbuf();
  const std::string s = text.str();
  EXPECT_EQ(s.rfind("<?xml", 0), 0u);
  EXPECT_NE(s.find("<polygon"), std::string::npos);
  EXPECT_NE(s.find("sequence 0   hm"), std::string::npos);
  EXPECT_NE(s.find("</svg>"), std::string::npos);
}

TEST(RenderCli, BadFilesAndIdsGetClearErrors) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("err.csv"), pl = tmp("err_pl.csv"), out = tmp("err.png");
  write_one_block_files(seqs, pl);
  const std::string base = kGrevit + " render --sequences " + seqs + " --bin 10,10,10 --out " + out;
  CmdResult r = run(base + " --placements " + pl + " --sequence-ids 7");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find("sequence 7 is not in " + seqs + " (it has sequences 0..0)"), std::string::npos) << r.out;
  // In the sequence file but not in the placements file.
  write_file(tmp("two.csv"), "sequence,x,y,z\n0,2,3,4\n1,2,2,2\n");
  r = run(kGrevit + " render --sequences " + tmp("two.csv") + " --bin 10,10,10 --out " + out + " --placements " + pl +
          " --sequence-ids 1");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find("sequence 1 is not in " + pl + " (it has sequences 0..0)"), std::string::npos) << r.out;
  write_file(tmp("bad_header.csv"), "sequence,x,y,z\n0,2,3,4\n");
  r = run(base + " --placements " + tmp("bad_header.csv"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find(tmp("bad_header.csv") + ":1: header 'sequence,x,y,z'"), std::string::npos) << r.out;
  write_file(tmp("wrong_block.csv"), "sequence,step,x,y,z,dx,dy,dz\n0,0,2,3,0,3,3,4\n");
  r = run(base + " --placements " + tmp("wrong_block.csv"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find("sequence 0, step 0 (3x3x4 at 2,3,0): not an orientation of its block 2x3x4"), std::string::npos)
      << r.out;
  r = run(base + " --placements " + tmp("missing.csv"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find("missing.csv: cannot open the placements file"), std::string::npos) << r.out;
  r = run(base + " --placements " + pl + " --step 5");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find("--step 5: sequence 0 in " + pl + " has only 1 placements"), std::string::npos) << r.out;
  r = run(kGrevit + " render --sequences " + seqs + " --bin 10,10,10 --placements " + pl + " --out " + tmp("x.jpg"));
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("expected a file name ending in .png or .svg"), std::string::npos) << r.out;
  r = run(base + " --placements " + pl + " --sequence-ids 0,x");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("'x' is not a sequence id"), std::string::npos) << r.out;
  r = run(base + " --compare " + pl);
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("expected two or more placements files"), std::string::npos) << r.out;
  r = run(base);
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("give exactly one of --placements FILE or --compare"), std::string::npos) << r.out;
  r = run(kGrevit + " view --sequences " + seqs + " --bin 10,10,10 --out " + tmp("v.html") + " --placements " +
          tmp("wrong_block.csv"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find("not an orientation of its block"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(tmp("v.html")));
}

// The viewer page in Debian's chromium, headless, from disk, with the network shut off (every
// host unresolvable, a proxy that does not exist): the page is opened at step K (the URL hash moves
// the slider through its input event), and its screenshot must show blocks and its console
// nothing but the page's own "rendered" line.
TEST(ViewCli, PageShowsBlocksInHeadlessChromiumOfflineWithoutErrors) {
  REQUIRE_GREVIT();
  if (std::system("command -v chromium > /dev/null 2>&1") != 0)
    GTEST_SKIP() << "no chromium: the viewer's browser test needs Debian's chromium (bash scripts/install_deps.sh)";
  const std::string seqs = kSource + "/data/random_10x10x10.csv", hm = tmp("v_hm.csv"), dbl = tmp("v_dbl.csv");
  ASSERT_EQ(run(kGrevit + " eval --policy hm --sequences " + seqs + " --bin 10,10,10 --count 3 --placements " + hm).code, 0);
  ASSERT_EQ(run(kGrevit + " eval --policy dbl --sequences " + seqs + " --bin 10,10,10 --count 3 --placements " + dbl).code, 0);
  const std::string page = tmp("view.html");
  CmdResult r = run(kGrevit + " view --sequences " + seqs + " --compare " + hm + "," + dbl + " --bin 10,10,10 --out " + page);
  ASSERT_EQ(r.code, 0) << r.out;
  const long step = 7;
  const auto placed = bpp::read_placements_file(dbl).at(2);
  ASSERT_GT(placed.size(), static_cast<size_t>(step));
  const std::string shot = tmp("view.png"), profile = tmp("chromium-profile");
  r = run("chromium --headless --no-sandbox --no-first-run --disable-extensions --user-data-dir=" + profile +
          " --enable-unsafe-swiftshader --use-angle=swiftshader --proxy-server=127.0.0.1:9"
          " --host-resolver-rules='MAP * ~NOTFOUND' --enable-logging=stderr --v=0 --window-size=900,600"
          " --screenshot=" + shot + " 'file://" + page + "#seq=2&run=1&step=" + std::to_string(step) + "'");
  ASSERT_EQ(r.code, 0) << r.out;
  // Console lines: the page's own, and nothing else (no error, no warning).
  std::istringstream lines(r.out);
  std::string line, rendered;
  for (std::string l; std::getline(lines, l);) {
    if (l.find(":CONSOLE") == std::string::npos) continue;
    if (l.find("grevit-view: rendered") != std::string::npos) rendered = l;
    else ADD_FAILURE() << "the page logged: " << l;
  }
  EXPECT_NE(rendered.find("sequence=2 run=v_dbl step=7 blocks=7"), std::string::npos) << r.out;
  EXPECT_NE(rendered.find("errors=0"), std::string::npos) << rendered;
  const render::Image img = read_png(shot);
  ASSERT_EQ(img.width, 900) << r.out;
  ASSERT_EQ(img.height, 600);
  // Blocks are viridis-coloured; the frame, floor and background are grey or white, the next
  // block's highlight red. Count block pixels in the 3D view (right of the 270-pixel panel).
  int block_pixels = 0;
  for (int y = 0; y < img.height; ++y)
    for (int x = 280; x < img.width; ++x) {
      const render::Rgb c = img.at(x, y);
      const bool red = c.r > c.g + 60 && c.r > c.b + 60;
      block_pixels += saturated(c) && !red;
    }
  EXPECT_GT(block_pixels, 5000) << "the 3D view shows no blocks";
}

namespace {

std::string file_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Temporary files a writer left in the folder of `path`.
std::vector<std::string> leftovers(const std::string& path) {
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(fs::path(path).parent_path()))
    if (e.path().filename().string().find(".tmp") != std::string::npos) out.push_back(e.path().string());
  return out;
}

}  // namespace

TEST(RenderCli, AWriteThatFailsLeavesTheOldFileAndIsAnError) {
  // Under a file-size limit (as on a full disk) render said "wrote x.png" and left a truncated
  // PNG, or an empty SVG or HTML page, or died of SIGXFSZ.
  REQUIRE_GREVIT();
  const std::string seqs = tmp("full.csv"), pl = tmp("full_pl.csv");
  write_one_block_files(seqs, pl);
  const std::string files = " --sequences " + seqs + " --placements " + pl + " --bin 10,10,10 --out ";
  for (const auto& [command, out, limit_kb] : std::vector<std::tuple<std::string, std::string, int>>{
           {"render", tmp("full.png"), 4}, {"render", tmp("full.svg"), 4}, {"view", tmp("full.html"), 100}}) {
    write_file(out, "the old picture");
    const CmdResult r = run("bash -c 'ulimit -f " + std::to_string(limit_kb) + "; exec " + kGrevit + " " + command +
                            files + out + "'");
    EXPECT_EQ(r.code, 1) << out << ": " << r.out;
    EXPECT_NE(r.out.find(out + ": cannot write the"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("File too large"), std::string::npos) << r.out;
    EXPECT_EQ(r.out.find("wrote"), std::string::npos) << r.out;
    EXPECT_EQ(file_text(out), "the old picture");
    EXPECT_EQ(leftovers(out), std::vector<std::string>{});
    // Without the limit the new file replaces the old one whole.
    ASSERT_EQ(run(kGrevit + " " + command + files + out).code, 0);
    EXPECT_GT(file_text(out).size(), 1000u);
  }
}

TEST(RenderCli, AnOutputThatIsAnInputFileIsRefused) {
  REQUIRE_GREVIT();
  const std::string seqs = tmp("in.csv"), pl = tmp("in_pl.csv");
  write_one_block_files(seqs, pl);
  const std::string original_seqs = file_text(seqs), original_pl = file_text(pl);
  // The same file by another name: a symbolic link, a hard link, another spelling of the path.
  fs::remove(tmp("link_pl.png"));
  fs::create_symlink(pl, tmp("link_pl.png"));
  fs::remove(tmp("hard_seqs.svg"));
  fs::create_hard_link(seqs, tmp("hard_seqs.svg"));
  const std::string base = " --sequences " + seqs + " --placements " + pl + " --bin 10,10,10 --out ";
  for (const auto& [command, out, input] : std::vector<std::tuple<std::string, std::string, std::string>>{
           {"render", tmp("link_pl.png"), pl},
           {"render", tmp("hard_seqs.svg"), seqs},
           {"view", scratch_dir().string() + "/./in.csv", seqs},
           {"view", tmp("in_pl.csv"), pl}}) {
    const CmdResult r = run(kGrevit + " " + command + base + out);
    EXPECT_EQ(r.code, 2) << out << ": " << r.out;
    EXPECT_NE(r.out.find("--out '" + out + "' is the input file '" + input + "'"), std::string::npos) << r.out;
  }
  EXPECT_EQ(file_text(seqs), original_seqs);
  EXPECT_EQ(file_text(pl), original_pl);
}

TEST(RenderCli, DuplicateIdsAndFiguresTooLargeForMemoryAreRefused) {
  REQUIRE_GREVIT();
  // 120 one-block sequences at 64 columns: a 40960 x 940 figure, about 1.2 GB drawn as PNG.
  std::string seqs_text = "sequence,x,y,z\n", pl_text = "sequence,step,x,y,z,dx,dy,dz\n", ids;
  for (int i = 0; i < 120; ++i) {
    seqs_text += std::to_string(i) + ",2,3,4\n";
    pl_text += std::to_string(i) + ",0,0,0,0,2,3,4\n";
    if (i) ids += ',';
    ids += std::to_string(i);
  }
  const std::string seqs = tmp("many.csv"), pl = tmp("many_pl.csv"), out = tmp("many.png");
  write_file(seqs, seqs_text);
  write_file(pl, pl_text);
  const std::string base = kGrevit + " render --sequences " + seqs + " --placements " + pl + " --bin 10,10,10 ";
  CmdResult r = run(base + "--sequence-ids 3,5,3 --out " + out);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("--sequence-ids: sequence 3 is named twice"), std::string::npos) << r.out;
  // Under a 600 MB address-space limit the estimate refuses the figure before allocating it.
  r = run("bash -c 'ulimit -v 600000; exec " + base + "--columns 64 --sequence-ids " + ids + " --out " + out + "'");
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find("40960x940 pixel figure (120 pictures in 64 columns) needs about"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(out));
  // The 500 ids at 64 columns: 40960 x 3760 pixels, about 5 GB.
  const render::FigureSize big = render::figure_size(500, 64);
  EXPECT_GT(render::raster_bytes(big.width, big.height), int64_t{4} << 30);
}
