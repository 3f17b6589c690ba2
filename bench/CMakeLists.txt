# One Google Benchmark program per bench/bench_*.cpp.
file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
foreach(src ${sources})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE grevit_agent benchmark::benchmark grevit_build_flags)
  if(name STREQUAL "bench_nn")  # times an Eigen product beside grevit's (Eigen is private to the layers)
    target_link_libraries(${name} PRIVATE Eigen3::Eigen)
  endif()
  target_compile_definitions(${name} PRIVATE GREVIT_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endforeach()

# The PyTorch update peer's input: one GREViTAgent::update dumped to safetensors
# (bench/peer_torch_update.py runs it).
add_executable(dump_update ${CMAKE_CURRENT_SOURCE_DIR}/dump_update.cpp)
target_link_libraries(dump_update PRIVATE grevit_agent grevit_build_flags)
