grevit_add_layer(bpp)
# bpp/agent/: the GREViT networks, patches, augmentation and planning. Split from bpp/ so that the
# environment, sequences and heuristics build and can be reused without the tensor stack.
add_subdirectory(agent)
# bpp/render/: pictures and the 3D viewer page (PNG and three.js dependencies stay out of grevit_bpp).
add_subdirectory(render)
