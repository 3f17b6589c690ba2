# The grevit command-line program: one file per subcommand under examples/grevit/.
file(GLOB grevit_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/grevit/*.cpp)
if(grevit_sources)
  add_executable(grevit ${grevit_sources})
  target_link_libraries(grevit PRIVATE grevit_agent grevit_render grevit_build_flags)
  install(TARGETS grevit RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()
# Small API demos: one program per examples/*.cpp.
file(GLOB demo_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
foreach(src ${demo_sources})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE grevit_nn grevit_build_flags)
endforeach()
