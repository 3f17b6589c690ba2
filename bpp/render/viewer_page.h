// The 3D viewer: one self-contained HTML page (the template bpp/render/viewer.html with three.js
// r111 and its OrbitControls from Debian's libjs-three inlined at build time) that shows packed
// bins in the browser: rotate and zoom, a slider over the placements, the next block highlighted
// at its chosen placement, a sequence and run picker, the packing ratio. It loads nothing from the
// network, so it works opened from disk.
#pragma once

#include <string>
#include <vector>

#include "bpp/environment.h"

namespace grevit::render {

struct ViewerSequence {
  long id = 0;                                        // the id in the sequence file
  std::vector<bpp::Block> blocks;                     // the sequence, in arrival order
  std::vector<std::vector<bpp::Placement>> runs;      // one list of placements per run
};

// The page for `sequences`, each with one placement list per name in `run_labels`.
std::string viewer_page(const std::string& title, const bpp::Bin& bin, const std::vector<std::string>& run_labels,
                        const std::vector<ViewerSequence>& sequences);

}  // namespace grevit::render
