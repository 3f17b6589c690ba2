# The Python module `grevit` (pybind11): build/python/grevit/ holds the package (its .py files
# copied from python/grevit/) and the compiled _grevit extension; PYTHONPATH=build/python.
# NO_EXTRAS: no link-time optimisation (the layers are not LTO-built; it only slows the link).
pybind11_add_module(grevit_python MODULE NO_EXTRAS grevit_python.cpp)
set_target_properties(grevit_python PROPERTIES OUTPUT_NAME _grevit
                      LIBRARY_OUTPUT_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/grevit)
target_link_libraries(grevit_python PRIVATE grevit_cli grevit_build_flags)
file(GLOB grevit_python_files CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/grevit/*.py)
foreach(f ${grevit_python_files})
  get_filename_component(n ${f} NAME)
  configure_file(${f} ${CMAKE_CURRENT_BINARY_DIR}/grevit/${n} COPYONLY)
endforeach()
if(GREVIT_BUILD_TESTS)
  # pytest of the bindings (and the Python example against grevit eval), from ctest.
  add_test(NAME python_bindings
           COMMAND ${Python_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/tests)
  set_tests_properties(python_bindings PROPERTIES TIMEOUT 900 ENVIRONMENT
    "PYTHONPATH=${CMAKE_CURRENT_BINARY_DIR};OMP_NUM_THREADS=1;GREVIT_SOURCE_DIR=${PROJECT_SOURCE_DIR};GREVIT_BINARY_DIR=${PROJECT_BINARY_DIR}")
endif()
