# ops.cpp holds the compute kernels: compiled once per instruction set, chosen at run time.
grevit_add_layer(tensor PORTABLE DEPS OpenMP::OpenMP_CXX ISA_SOURCES ops.cpp)
# Eigen (header-only) is used inside tensor's sources only (no header includes it): BUILD_INTERFACE
# keeps it out of the installed package.
target_link_libraries(grevit_tensor PRIVATE $<BUILD_INTERFACE:Eigen3::Eigen>)
