// grevit/version.h (generated into the build's include/ from project(grevit VERSION ...)): the
// in-tree build finds it the way an installed consumer does, and it says the project's version.
#include "grevit/version.h"

#include <gtest/gtest.h>

#include <fstream>
#include <regex>
#include <sstream>
#include <string>

namespace {

TEST(Version, StringIsItsNumbers) {
  const std::string from_numbers = std::to_string(GREVIT_VERSION_MAJOR) + "." + std::to_string(GREVIT_VERSION_MINOR) +
                                   "." + std::to_string(GREVIT_VERSION_PATCH);
  EXPECT_EQ(std::string(GREVIT_VERSION_STRING), from_numbers);
}

TEST(Version, IsTheProjectVersionOfCMakeLists) {
  std::ifstream file(std::string(GREVIT_SOURCE_DIR) + "/CMakeLists.txt");
  ASSERT_TRUE(file) << "cannot read " << GREVIT_SOURCE_DIR << "/CMakeLists.txt";
  std::ostringstream text;
  text << file.rdbuf();
  const std::string cmake_lists = text.str();
  std::smatch match;
  ASSERT_TRUE(std::regex_search(cmake_lists, match, std::regex(R"(project\(grevit VERSION ([0-9]+\.[0-9]+\.[0-9]+))")));
  EXPECT_EQ(std::string(GREVIT_VERSION_STRING), match[1].str());
}

}  // namespace
