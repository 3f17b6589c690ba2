grevit_add_layer(bpp)
# bpp/agent/: the GREViT networks, patches, augmentation and planning. Split from bpp/ so that the
# environment, sequences and heuristics build and can be reused without the tensor stack.
add_subdirectory(agent)
