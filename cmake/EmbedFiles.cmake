# Writes a C++ file that holds the bytes of some files, one std::string_view per file:
#   cmake -DOUT=assets.cpp -DNAMESPACE=ns -DSYMBOLS="a|b" -DFILES="/path/a|/path/b" -P EmbedFiles.cmake
# ("|" separates the items: a ";" would split the command line of add_custom_command).
# (CMake reads each file as hex and rewrites it as an array initialiser; no tool beyond CMake.)
string(REPLACE "|" ";" SYMBOLS "${SYMBOLS}")
string(REPLACE "|" ";" FILES "${FILES}")
set(text "// Generated from ${FILES} by cmake/EmbedFiles.cmake: do not edit.\n#include <string_view>\n\nnamespace ${NAMESPACE} {\n")
foreach(symbol file IN ZIP_LISTS SYMBOLS FILES)
  file(READ "${file}" bytes HEX)
  string(LENGTH "${bytes}" hex_length)
  math(EXPR size "${hex_length} / 2")
  string(REGEX REPLACE "([0-9a-f][0-9a-f])" "0x\\1," bytes "${bytes}")
  string(APPEND text "namespace { const unsigned char ${symbol}_bytes[] = {${bytes}0}; }\n"
         "extern const std::string_view ${symbol}(reinterpret_cast<const char*>(${symbol}_bytes), ${size});\n")
endforeach()
string(APPEND text "}  // namespace ${NAMESPACE}\n")
file(WRITE "${OUT}.tmp" "${text}")
file(RENAME "${OUT}.tmp" "${OUT}")
