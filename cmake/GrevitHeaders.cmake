# Installed headers. In the tree a layer's headers include each other by "<layer>/<file>.h"
# (the source root is on the include path); installed, the only include directory is
# <prefix>/include, so every header lives under include/grevit/ and its project includes must
# say "grevit/<layer>/<file>.h". The installed copies are generated into the build tree
# (package-include/grevit/...) with those includes rewritten, so the sources stay as they are.

set(GREVIT_PACKAGE_INCLUDE_DIR ${PROJECT_BINARY_DIR}/package-include)
# The folders whose includes are rewritten: the installed layers' top-level names.
set(GREVIT_HEADER_ROOTS tensor autograd nn rl parallel bpp)

# grevit_install_headers(<dir> TARGET <target> COMPONENT <component> [RECURSE]): the headers in
# <dir> (relative to the source root, e.g. bpp/agent; with RECURSE those of its subfolders too),
# generated when <target> is built and installed with <component> as include/grevit/<dir>/.
function(grevit_install_headers dir)
  cmake_parse_arguments(ARG "RECURSE" "TARGET;COMPONENT" "" ${ARGN})
  if(ARG_RECURSE)
    file(GLOB_RECURSE headers CONFIGURE_DEPENDS RELATIVE ${PROJECT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/${dir}/*.h)
  else()
    file(GLOB headers CONFIGURE_DEPENDS RELATIVE ${PROJECT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/${dir}/*.h)
  endif()
  if(NOT headers)
    return()
  endif()
  set(sources)
  set(generated)
  foreach(header IN LISTS headers)
    list(APPEND sources ${PROJECT_SOURCE_DIR}/${header})
    list(APPEND generated ${GREVIT_PACKAGE_INCLUDE_DIR}/grevit/${header})
  endforeach()
  string(JOIN "|" header_list ${headers})
  string(JOIN "|" root_list ${GREVIT_HEADER_ROOTS})
  string(MAKE_C_IDENTIFIER ${dir} name)
  add_custom_command(OUTPUT ${generated}
    COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DOUTPUT_DIR=${GREVIT_PACKAGE_INCLUDE_DIR}/grevit
            "-DHEADERS=${header_list}" "-DROOTS=${root_list}"
            -P ${PROJECT_SOURCE_DIR}/cmake/RewriteIncludes.cmake
    DEPENDS ${sources} ${PROJECT_SOURCE_DIR}/cmake/RewriteIncludes.cmake
    COMMENT "Generating the installed headers of ${dir}/" VERBATIM)
  add_custom_target(grevit_package_headers_${name} DEPENDS ${generated})
  # Built with the library, so that installing after building the library finds its headers.
  add_dependencies(${ARG_TARGET} grevit_package_headers_${name})
  foreach(header IN LISTS headers)
    get_filename_component(folder ${header} DIRECTORY)
    install(FILES ${GREVIT_PACKAGE_INCLUDE_DIR}/grevit/${header} DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/grevit/${folder}
            COMPONENT ${ARG_COMPONENT})
  endforeach()
endfunction()
