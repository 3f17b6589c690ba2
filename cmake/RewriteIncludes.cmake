# Script mode (cmake/GrevitHeaders.cmake runs it):
#   cmake -DSOURCE_DIR=<root> -DOUTPUT_DIR=<dir> -DHEADERS=a/x.h|b/y.h -DROOTS=tensor|nn -P RewriteIncludes.cmake
# Copies each header from SOURCE_DIR to OUTPUT_DIR, turning every include directive of
# "<root>/..." (a root in ROOTS) into "grevit/<root>/...". Only directives at the start of a
# line are rewritten; comments and strings that mention a path keep it.
foreach(var SOURCE_DIR OUTPUT_DIR HEADERS ROOTS)
  if(NOT DEFINED ${var})
    message(FATAL_ERROR "RewriteIncludes.cmake: -D${var}=... is required")
  endif()
endforeach()
string(REPLACE "|" ";" headers "${HEADERS}")
string(REPLACE "|" ";" roots "${ROOTS}")
string(JOIN "|" root_alternatives ${roots})
foreach(header IN LISTS headers)
  file(READ ${SOURCE_DIR}/${header} text)
  # CMake's ^ only anchors at the start of the whole text, so a leading newline stands in for
  # "start of a line"; each match keeps its own newline, so consecutive lines all match.
  string(REGEX REPLACE "(\n[ \t]*#[ \t]*include[ \t]*[\"<])(${root_alternatives})/" "\\1grevit/\\2/"
         text "\n${text}")
  string(SUBSTRING "${text}" 1 -1 text)
  file(WRITE ${OUTPUT_DIR}/${header} "${text}")
endforeach()
