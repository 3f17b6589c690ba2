# grevit_add_layer(<layer> [PORTABLE] [DEPS <targets>...] [ISA_SOURCES <files>...]): one static
# library per top-level folder, built from every .cpp in it. In the tree its headers are included
# as "<layer>/<file>.h"; installed they are include/grevit/<layer>/<file>.h, included as
# <grevit/<layer>/<file>.h> (cmake/GrevitHeaders.cmake rewrites the installed copies' includes).
# The build's include/ holds generated headers (grevit/version.h) for both.
# PORTABLE: compiled for the baseline instruction set even with GREVIT_NATIVE (the library layers
# a package user links); ISA_SOURCES are compiled once per instruction set and dispatched at run
# time (cmake/GrevitIsa.cmake).
function(grevit_add_layer layer)
  cmake_parse_arguments(ARG "PORTABLE" "" "DEPS;ISA_SOURCES" ${ARGN})
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
  foreach(isa_source IN LISTS ARG_ISA_SOURCES)
    list(REMOVE_ITEM sources ${CMAKE_CURRENT_SOURCE_DIR}/${isa_source})
  endforeach()
  if(NOT sources AND NOT ARG_ISA_SOURCES)  # a layer still without code: an interface target over its dependencies
    add_library(grevit_${layer} INTERFACE)
    target_link_libraries(grevit_${layer} INTERFACE ${ARG_DEPS})
    target_compile_features(grevit_${layer} INTERFACE cxx_std_20)
    return()
  endif()
  add_library(grevit_${layer} STATIC ${sources})
  add_library(grevit::${layer} ALIAS grevit_${layer})
  set_target_properties(grevit_${layer} PROPERTIES EXPORT_NAME ${layer})
  target_include_directories(grevit_${layer} PUBLIC
    $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
    $<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/include>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
  # The headers need C++20: a consumer that sets no standard gets it from the target.
  target_compile_features(grevit_${layer} PUBLIC cxx_std_20)
  if(ARG_PORTABLE)
    set(flags grevit_warnings)
  else()
    set(flags grevit_build_flags)
  endif()
  target_link_libraries(grevit_${layer} PUBLIC ${ARG_DEPS} PRIVATE $<BUILD_INTERFACE:${flags}>)
  if(ARG_ISA_SOURCES)
    grevit_add_isa_sources(grevit_${layer} ${ARG_ISA_SOURCES})
  endif()
endfunction()
