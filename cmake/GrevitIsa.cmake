# Run-time instruction-set dispatch (tensor/cpu_isa.h).
#
# grevit_add_isa_sources(<target> <source>...) compiles each source once per instruction set and
# adds the objects to <target>: on x86-64 the baseline (the compiler's default, SSE2), x86-64-v3
# (AVX2, FMA) and x86-64-v4 (AVX-512 F/BW/CD/DQ/VL); elsewhere the baseline only. Each build sees
# GREVIT_ISA_NS (isa_baseline, isa_avx2, isa_avx512), the namespace its functions are defined in;
# every other symbol an object defines is made local to it (below). The target gets
# GREVIT_X86_ISA_VARIANTS when the wider builds exist, for its dispatching code.
# With GREVIT_NATIVE the builds are tuned (-mtune, never -march) for the build machine.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  set(GREVIT_ISAS baseline avx2 avx512)
else()
  set(GREVIT_ISAS baseline)
endif()
set(GREVIT_ISA_FLAGS_baseline "")
set(GREVIT_ISA_FLAGS_avx2 -march=x86-64-v3)
set(GREVIT_ISA_FLAGS_avx512 -march=x86-64-v4)

function(grevit_add_isa_sources target)
  foreach(isa IN LISTS GREVIT_ISAS)
    set(objects ${target}_isa_${isa})
    add_library(${objects} OBJECT ${ARGN})
    target_compile_definitions(${objects} PRIVATE GREVIT_ISA_NS=isa_${isa})
    # -fno-gnu-unique: GCC emits the static locals of inline functions (libstdc++'s digit table,
    # Eigen's cache sizes) as "unique" symbols, which cannot be made local; plain weak ones can.
    target_compile_options(${objects} PRIVATE ${GREVIT_ISA_FLAGS_${isa}} $<$<BOOL:${GREVIT_NATIVE}>:-mtune=native>
                           $<$<CXX_COMPILER_ID:GNU>:-fno-gnu-unique>)
    target_include_directories(${objects} PRIVATE ${PROJECT_SOURCE_DIR})
    target_link_libraries(${objects} PRIVATE Eigen3::Eigen OpenMP::OpenMP_CXX grevit_warnings)
    # Every inline function and template a build instantiates (std::string's, Eigen's) is a weak
    # symbol the linker would merge with another build's copy of it, compiled for another
    # instruction set: an AVX-512 copy could then run on a CPU without it, and Eigen's aligned
    # allocation of one build (its own aligned malloc at 64-byte alignment) could be freed by
    # another's (plain free), which AddressSanitizer caught as a heap overflow. Only the symbols of the
    # build's own namespace stay global; the rest become local to the object, one copy per build.
    set(localized_objects "")
    foreach(source IN LISTS ARGN)
      get_filename_component(stem ${source} NAME_WE)
      set(localized ${CMAKE_CURRENT_BINARY_DIR}/${objects}_${stem}.o)
      list(APPEND localized_objects ${localized})
    endforeach()
    add_custom_command(OUTPUT ${localized_objects}
      COMMAND ${CMAKE_COMMAND} -DOBJCOPY=${CMAKE_OBJCOPY} -DKEEP=*isa_${isa}*
              "-DINPUTS=$<TARGET_OBJECTS:${objects}>" "-DOUTPUTS=${localized_objects}"
              -P ${PROJECT_SOURCE_DIR}/cmake/localize_objects.cmake
      DEPENDS ${objects} $<TARGET_OBJECTS:${objects}> ${PROJECT_SOURCE_DIR}/cmake/localize_objects.cmake
      COMMENT "Localizing the ${isa} build's inline functions of ${target}" VERBATIM)
    set_source_files_properties(${localized_objects} PROPERTIES EXTERNAL_OBJECT TRUE GENERATED TRUE)
    target_sources(${target} PRIVATE ${localized_objects})
  endforeach()
  if(avx512 IN_LIST GREVIT_ISAS)
    target_compile_definitions(${target} PRIVATE GREVIT_X86_ISA_VARIANTS=1)
  endif()
endfunction()
