# bpp/render/: pictures of packed bins (PNG through stb_image_write, SVG) and the 3D viewer page
# (three.js inlined). A target of its own, so that grevit_bpp keeps depending on the standard
# library only; the grevit CLI (render, view) and tests/render use it.
find_path(GREVIT_STB_INCLUDE_DIR stb_image_write.h PATH_SUFFIXES stb)
find_library(GREVIT_STB_LIBRARY stb)
# three.js from Debian's libjs-three (r111; npm is not reachable from CI), with its OrbitControls.
find_file(GREVIT_THREE_JS three.min.js PATHS /usr/share/javascript/three /usr/share/nodejs/three/build NO_DEFAULT_PATH)
find_file(GREVIT_ORBIT_CONTROLS_JS OrbitControls.js
          PATHS /usr/share/javascript/three/examples/js/controls /usr/share/nodejs/three/examples/js/controls NO_DEFAULT_PATH)
foreach(dep GREVIT_STB_INCLUDE_DIR GREVIT_STB_LIBRARY GREVIT_THREE_JS GREVIT_ORBIT_CONTROLS_JS)
  if(NOT ${dep})
    message(FATAL_ERROR "${dep} not found: bpp/render needs Debian's libstb-dev and libjs-three "
                        "(bash scripts/install_deps.sh installs them)")
  endif()
endforeach()

# The viewer's page template and the JavaScript it inlines, as string_views (cmake/EmbedFiles.cmake).
set(assets_cpp ${CMAKE_CURRENT_BINARY_DIR}/viewer_assets.cpp)
set(asset_files ${CMAKE_CURRENT_SOURCE_DIR}/viewer.html ${GREVIT_THREE_JS} ${GREVIT_ORBIT_CONTROLS_JS})
string(JOIN "|" asset_list ${asset_files})
add_custom_command(OUTPUT ${assets_cpp}
  COMMAND ${CMAKE_COMMAND} -DOUT=${assets_cpp} -DNAMESPACE=grevit::render::assets
          "-DSYMBOLS=viewer_html|three_js|orbit_controls_js" "-DFILES=${asset_list}"
          -P ${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake
  DEPENDS ${asset_files} ${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake
  COMMENT "Embedding the viewer page and three.js" VERBATIM)

file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(grevit_render STATIC ${sources} ${assets_cpp})
add_library(grevit::render ALIAS grevit_render)
target_include_directories(grevit_render SYSTEM PUBLIC ${GREVIT_STB_INCLUDE_DIR})
target_link_libraries(grevit_render PUBLIC grevit_bpp ${GREVIT_STB_LIBRARY} PRIVATE $<BUILD_INTERFACE:grevit_build_flags>)
