# The fused attention kernel: compiled once per instruction set, chosen at run time.
grevit_add_layer(nn PORTABLE DEPS grevit_autograd ISA_SOURCES neighbourhood_attention_kernel.cpp)
# The safetensors header is parsed with nlohmann-json, header-only and used only inside nn's own
# sources: BUILD_INTERFACE keeps it out of the installed package, so consumers need not have it.
# Eigen (the attention kernel's products) likewise.
target_link_libraries(grevit_nn PRIVATE $<BUILD_INTERFACE:nlohmann_json::nlohmann_json>
                      $<BUILD_INTERFACE:Eigen3::Eigen>)
