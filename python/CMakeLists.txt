# The Python module `grevit` (pybind11): build/python/grevit/ holds the package (its .py files
# copied from python/grevit/) and the compiled _grevit extension; PYTHONPATH=build/python.
# NO_EXTRAS: no link-time optimisation (the layers are not LTO-built; it only slows the link).
pybind11_add_module(grevit_python MODULE NO_EXTRAS grevit_python.cpp)
set_target_properties(grevit_python PROPERTIES OUTPUT_NAME _grevit
                      LIBRARY_OUTPUT_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/grevit)
target_link_libraries(grevit_python PRIVATE grevit_cli grevit_build_flags)
# grevit.__version__: the project's version, so the module and the C++ package never disagree.
target_compile_definitions(grevit_python PRIVATE GREVIT_PYTHON_VERSION="${PROJECT_VERSION}")
file(GLOB grevit_python_files CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/grevit/*.py)
foreach(f ${grevit_python_files})
  get_filename_component(n ${f} NAME)
  configure_file(${f} ${CMAKE_CURRENT_BINARY_DIR}/grevit/${n} COPYONLY)
endforeach()

# `cmake --install build --component python`: the package (the extension and python/grevit/*.py)
# into the site directory that the interpreter it was built for searches for this install prefix
# (python/site_dir.py: /usr/local/lib/python3.11/dist-packages for Debian's python3 and the
# default prefix), so `import grevit` then works with no PYTHONPATH. Kept relative to the prefix,
# so `cmake --install --prefix DIR` puts it in DIR's own lib/... .
set(GREVIT_PYTHON_INSTALL_DIR "" CACHE PATH
    "Where the python component installs the grevit package (relative: under the install prefix); empty: the interpreter's site directory for the prefix")
if(GREVIT_PYTHON_INSTALL_DIR)
  set(grevit_python_install_dir ${GREVIT_PYTHON_INSTALL_DIR})
else()
  # Computed at every configure (not cached), so a changed CMAKE_INSTALL_PREFIX is followed.
  execute_process(COMMAND ${Python_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/site_dir.py ${CMAKE_INSTALL_PREFIX}
                  OUTPUT_VARIABLE grevit_python_install_dir OUTPUT_STRIP_TRAILING_WHITESPACE
                  RESULT_VARIABLE site_dir_result ERROR_VARIABLE site_dir_error)
  if(NOT site_dir_result EQUAL 0 OR grevit_python_install_dir STREQUAL "")
    message(FATAL_ERROR "python/site_dir.py could not tell where ${Python_EXECUTABLE} finds packages under "
                        "${CMAKE_INSTALL_PREFIX}: ${site_dir_error} (set GREVIT_PYTHON_INSTALL_DIR)")
  endif()
endif()
message(STATUS "grevit Python package: cmake --install puts it in ${grevit_python_install_dir}/grevit")
install(TARGETS grevit_python LIBRARY DESTINATION ${grevit_python_install_dir}/grevit COMPONENT python)
install(FILES ${grevit_python_files} DESTINATION ${grevit_python_install_dir}/grevit COMPONENT python)

if(GREVIT_BUILD_TESTS)
  # pytest of the bindings (and the Python example against grevit eval), from ctest.
  add_test(NAME python_bindings
           COMMAND ${Python_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/tests)
  set_tests_properties(python_bindings PROPERTIES TIMEOUT 900 ENVIRONMENT
    "PYTHONPATH=${CMAKE_CURRENT_BINARY_DIR};OMP_NUM_THREADS=1;GREVIT_SOURCE_DIR=${PROJECT_SOURCE_DIR};GREVIT_BINARY_DIR=${PROJECT_BINARY_DIR};GREVIT_CMAKE_COMMAND=${CMAKE_COMMAND}")
endif()
