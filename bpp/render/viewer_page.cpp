#include "bpp/render/viewer_page.h"

#include <cstdio>
#include <sstream>
#include <stdexcept>
#include <string_view>
#include <utility>
#include <vector>

namespace grevit::render {

namespace assets {  // cmake/EmbedFiles.cmake writes these into the build folder
extern const std::string_view viewer_html, three_js, orbit_controls_js;
}  // namespace assets

namespace {

// A JSON string literal that is also safe inside a <script> element ("<" escaped, so no "</script>").
std::string json_string(const std::string& s) {
  std::string out = "\"";
  for (unsigned char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += static_cast<char>(c);
    } else if (c < 0x20 || c == '<' || c == '>' || c == '&') {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04x", c);
      out += buf;
    } else {
      out += static_cast<char>(c);
    }
  }
  return out + "\"";
}

std::string html_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '<') out += "&lt;";
    else if (c == '>') out += "&gt;";
    else if (c == '&') out += "&amp;";
    else if (c == '"') out += "&quot;";
    else out += c;
  }
  return out;
}

// The template with each marker replaced, in one pass: inserted text is never searched for
// markers. Every marker must occur in the template.
std::string fill(std::string_view page, const std::vector<std::pair<std::string, std::string_view>>& markers) {
  std::string out;
  std::vector<bool> seen(markers.size(), false);
  size_t pos = 0;
  while (true) {
    size_t best = std::string_view::npos, which = 0;
    for (size_t m = 0; m < markers.size(); ++m) {
      const size_t at = page.find(markers[m].first, pos);
      if (at < best) best = at, which = m;
    }
    if (best == std::string_view::npos) break;
    out.append(page.substr(pos, best - pos));
    out.append(markers[which].second);
    seen[which] = true;
    pos = best + markers[which].first.size();
  }
  out.append(page.substr(pos));
  for (size_t m = 0; m < markers.size(); ++m)
    if (!seen[m]) throw std::logic_error("bpp/render/viewer.html has no " + markers[m].first);
  return out;
}

}  // namespace

std::string viewer_page(const std::string& title, const bpp::Bin& bin, const std::vector<std::string>& run_labels,
                        const std::vector<ViewerSequence>& sequences) {
  std::ostringstream data;
  data << "var GREVIT = {\"bin\": [" << bin.X << ", " << bin.Y << ", " << bin.Z << "], \"runs\": [";
  for (size_t i = 0; i < run_labels.size(); ++i) data << (i ? ", " : "") << json_string(run_labels[i]);
  data << "],\n\"sequences\": [";
  for (size_t s = 0; s < sequences.size(); ++s) {
    const auto& seq = sequences[s];
    data << (s ? ",\n" : "") << "{\"id\": " << seq.id << ", \"blocks\": [";
    for (size_t k = 0; k < seq.blocks.size(); ++k)
      data << (k ? "," : "") << '[' << seq.blocks[k].x << ',' << seq.blocks[k].y << ',' << seq.blocks[k].z << ']';
    data << "], \"placements\": [";
    for (size_t r = 0; r < seq.runs.size(); ++r) {
      data << (r ? ", " : "") << '[';
      for (size_t k = 0; k < seq.runs[r].size(); ++k) {
        const auto& p = seq.runs[r][k];
        data << (k ? "," : "") << '[' << p.x << ',' << p.y << ',' << p.z << ',' << p.dx << ',' << p.dy << ',' << p.dz << ']';
      }
      data << ']';
    }
    data << "]}";
  }
  data << "]};";
  const std::string escaped_title = html_escape(title), script = data.str();
  return fill(assets::viewer_html, {{"@TITLE@", escaped_title},
                                    {"/*@DATA@*/", script},
                                    {"/*@THREE_JS@*/", assets::three_js},
                                    {"/*@ORBIT_CONTROLS_JS@*/", assets::orbit_controls_js}});
}

}  // namespace grevit::render
