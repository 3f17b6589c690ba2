#include <cstdlib>
#include <filesystem>
#include <system_error>

#include "bpp/error.h"
#include "commands.h"

namespace grevit::cli {

std::string find_data_dir() {
  namespace fs = std::filesystem;
  std::vector<fs::path> tried;
  if (const char* env = std::getenv("GREVIT_DATA_DIR"); env && *env) tried.emplace_back(env);
  tried.emplace_back(fs::path("data"));
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    const fs::path dir = exe.parent_path();
    tried.push_back(dir / ".." / "data");
    tried.push_back(dir / ".." / ".." / "data");
    tried.push_back(dir / ".." / "share" / "grevit" / "data");
  }
  for (const auto& p : tried) {
    if (fs::is_directory(p, ec)) return fs::weakly_canonical(p, ec).string();
  }
  std::string where;
  for (const auto& p : tried) where += (where.empty() ? "" : ", ") + p.string();
  throw bpp::InputError("cannot find the data folder (looked in: " + where +
                        "); set GREVIT_DATA_DIR or pass --sequences FILE");
}

}  // namespace grevit::cli
