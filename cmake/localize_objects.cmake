# Script mode: cmake -DOBJCOPY=... -DKEEP=<wildcard> -DINPUTS=<objects> -DOUTPUTS=<objects> -P ...
# Copies each object, keeping global only the symbols that match KEEP (cmake/GrevitIsa.cmake).
# The COMDAT groups go first: the linker keeps one group of a name across objects, and a group
# whose symbols are local to this object must not be dropped in favour of another object's.
# INPUTS come in the order of the sources, as OUTPUTS were named.
set(inputs "${INPUTS}")
list(LENGTH inputs count)
list(LENGTH OUTPUTS expected)
if(NOT count EQUAL expected)
  message(FATAL_ERROR "localize_objects: ${count} objects for ${expected} outputs")
endif()
math(EXPR last "${count} - 1")
foreach(i RANGE ${last})
  list(GET inputs ${i} input)
  list(GET OUTPUTS ${i} output)
  execute_process(COMMAND ${OBJCOPY} --remove-section=.group --wildcard "--keep-global-symbol=${KEEP}" ${input} ${output}
                  RESULT_VARIABLE rc)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "localize_objects: ${OBJCOPY} failed on ${input}")
  endif()
endforeach()
