grevit_add_layer(bpp)
# Item distribution files (bpp/items.cpp) are JSON, read with nlohmann-json (header-only); linked
# for the build only, so the installed static library asks nothing of its consumers.
find_package(nlohmann_json 3 REQUIRED)
target_link_libraries(grevit_bpp PRIVATE $<BUILD_INTERFACE:nlohmann_json::nlohmann_json>)
# The pct stability rule's least squares (bpp/stability.cpp): Eigen, header-only, for the build only.
target_link_libraries(grevit_bpp PRIVATE $<BUILD_INTERFACE:Eigen3::Eigen>)
# bpp/agent/: the GREViT networks, patches, augmentation and planning. Split from bpp/ so that the
# environment, sequences and heuristics build and can be reused without the tensor stack.
add_subdirectory(agent)
# bpp/render/: pictures and the 3D viewer page (PNG and three.js dependencies stay out of grevit_bpp).
add_subdirectory(render)
