# grevit_add_layer(<layer> [DEPS <targets>...]): one static library per top-level folder,
# built from every .cpp in it. Headers are included as "<layer>/<file>.h" both in the tree and
# after installation (include/grevit/<layer>/<file>.h).
function(grevit_add_layer layer)
  cmake_parse_arguments(ARG "" "" "DEPS" ${ARGN})
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
  if(NOT sources)  # a layer still without code: an interface target over its dependencies
    add_library(grevit_${layer} INTERFACE)
    target_link_libraries(grevit_${layer} INTERFACE ${ARG_DEPS})
    return()
  endif()
  add_library(grevit_${layer} STATIC ${sources})
  add_library(grevit::${layer} ALIAS grevit_${layer})
  set_target_properties(grevit_${layer} PROPERTIES EXPORT_NAME ${layer})
  target_include_directories(grevit_${layer} PUBLIC
    $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/grevit>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
  target_link_libraries(grevit_${layer} PUBLIC ${ARG_DEPS} PRIVATE $<BUILD_INTERFACE:grevit_build_flags>)
endfunction()
