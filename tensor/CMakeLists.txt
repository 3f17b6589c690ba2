grevit_add_layer(tensor DEPS OpenMP::OpenMP_CXX)
# Eigen (header-only) is used inside tensor's sources only (no header includes it): BUILD_INTERFACE
# keeps it out of the installed package.
target_link_libraries(grevit_tensor PRIVATE $<BUILD_INTERFACE:Eigen3::Eigen>)
