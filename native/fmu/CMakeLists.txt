# The native FMUs of issue 13 (docs/native_fmu.md): RIAPCController.so and PUMA560Plant.so, the
# FMI 2.0 and FMI 3.0 Co-Simulation binaries of dist/native/*.fmu and dist/native-fmi3/*.fmu (one
# binary exports both APIs, issue 21).  Included by the root CMakeLists.txt
# (add_subdirectory(native/fmu), after riapc_core), so `pip install .` builds them next to
# riapc._native; `riapc build` (riapc/fmi/native_build.py) only zips them with the resources.
#
# Installed into the package as riapc/_fmu_bin/: the two binaries (RUNPATH $ORIGIN) and every
# shared library they need that is not part of a base Linux system (libpinocchio_default.so and
# the Boost it needs, found with file(GET_RUNTIME_DEPENDENCIES)): the FMU's binaries/linux64/.
#
# The binaries travel to other machines, so their instruction set is portable by default
# (RIAPC_FMU_ARCH = x86-64-v2: SSE4.2, no AVX/FMA) and the core is compiled once more for them;
# RIAPC_FMU_ARCH=core links the module's riapc_core (built with RIAPC_ARCH) instead.

set(RIAPC_FMU_ARCH "x86-64-v2" CACHE STRING
  "-march= of the native FMU binaries (x86-64-v2, x86-64, x86-64-v3, native...), or 'core' to link riapc_core as built for the module")

if(NOT TARGET riapc_core OR NOT TARGET riapc_pinocchio)
  message(FATAL_ERROR "native/fmu: add_subdirectory(native/fmu) must come after the riapc_core target in the root CMakeLists.txt")
endif()

# ---- the core for the FMUs
if(RIAPC_FMU_ARCH STREQUAL "core")
  set(_fmu_core riapc_core)
else()
  include(CheckCXXCompilerFlag)
  check_cxx_compiler_flag("-march=${RIAPC_FMU_ARCH}" _riapc_fmu_arch_ok)
  if(NOT _riapc_fmu_arch_ok)
    message(FATAL_ERROR "native/fmu: the compiler does not accept -march=${RIAPC_FMU_ARCH} (set RIAPC_FMU_ARCH)")
  endif()
  get_target_property(_core_src riapc_core SOURCES)
  get_target_property(_core_dir riapc_core SOURCE_DIR)
  get_target_property(_core_inc riapc_core INCLUDE_DIRECTORIES)
  get_target_property(_core_defs riapc_core INTERFACE_COMPILE_DEFINITIONS)
  set(_src)
  foreach(_f IN LISTS _core_src)
    if(IS_ABSOLUTE "${_f}")
      list(APPEND _src "${_f}")
    else()
      list(APPEND _src "${_core_dir}/${_f}")
    endif()
  endforeach()
  add_library(riapc_fmu_core STATIC ${_src})
  target_include_directories(riapc_fmu_core PUBLIC ${_core_inc})
  target_link_libraries(riapc_fmu_core PUBLIC riapc_pinocchio)
  target_compile_definitions(riapc_fmu_core PUBLIC ${_core_defs})
  target_compile_options(riapc_fmu_core PRIVATE -O3 -march=${RIAPC_FMU_ARCH} -ffp-contract=off -fvisibility=hidden
    -fvisibility-inlines-hidden)
  set_target_properties(riapc_fmu_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
  set(_fmu_core riapc_fmu_core)
endif()

# ---- the two FMU binaries: the FMI layer (compiled once, an object library) + each model's sources
# fmi2_api.cpp and fmi3_api.cpp (+ fmi3_support.cpp): both APIs from the same binaries (docs/native_fmu.md, FMI 3.0).
add_library(riapc_fmu_common OBJECT src/fmi2_api.cpp src/fmi3_api.cpp src/fmi3_support.cpp src/slave.cpp src/slave_checks.cpp src/slave_state.cpp
  src/slave_values.cpp src/resources.cpp src/resources_data.cpp)
target_include_directories(riapc_fmu_common PRIVATE fmi2 fmi3 src)
target_link_libraries(riapc_fmu_common PRIVATE ${_fmu_core})
set_target_properties(riapc_fmu_common PROPERTIES POSITION_INDEPENDENT_CODE ON CXX_VISIBILITY_PRESET hidden
  VISIBILITY_INLINES_HIDDEN ON)
set(RIAPC_FMU_TARGETS)
function(riapc_fmu_options target)
  if(NOT RIAPC_FMU_ARCH STREQUAL "core")
    target_compile_options(${target} PRIVATE -march=${RIAPC_FMU_ARCH})
  endif()
  # -ffp-contract=off: no fused multiply-add, so the plant's RK4 equals numpy's to the bit.
  target_compile_options(${target} PRIVATE -O2 -ffp-contract=off -Wall -Wextra -Wno-unused-parameter)
endfunction()
riapc_fmu_options(riapc_fmu_common)
function(riapc_fmu_binary id)  # id = the modelIdentifier; ARGN = the model's own sources
  add_library(${id} SHARED $<TARGET_OBJECTS:riapc_fmu_common> ${ARGN})
  target_include_directories(${id} PRIVATE fmi2 fmi3 src)
  target_link_libraries(${id} PRIVATE ${_fmu_core} riapc_pinocchio)
  riapc_fmu_options(${id})
  target_link_options(${id} PRIVATE -Wl,--no-undefined -Wl,--exclude-libs,ALL)
  if(NOT WIN32)  # only fmi2*/fmi3* in the dynamic symbol table (the mingw DLLs export only the dllexport'ed names)
    target_link_options(${id} PRIVATE "-Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/exports.map")
    set_property(TARGET ${id} APPEND PROPERTY LINK_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/exports.map")
  endif()
  set_target_properties(${id} PROPERTIES
    PREFIX "" OUTPUT_NAME "${id}"
    CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON
    INSTALL_RPATH "$ORIGIN" BUILD_RPATH "${_cmeel_prefix}/lib"
    LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/fmu_bin")
  set(RIAPC_FMU_TARGETS ${RIAPC_FMU_TARGETS} ${id} PARENT_SCOPE)
endfunction()
riapc_fmu_binary(RIAPCController src/controller_slave.cpp)
riapc_fmu_binary(PUMA560Plant src/plant_slave.cpp src/plant.cpp)

install(TARGETS ${RIAPC_FMU_TARGETS} LIBRARY DESTINATION riapc/_fmu_bin)
# The non-base libraries they load (libpinocchio_default.so, libboost_serialization...), copied
# next to them: the FMU's binaries/linux64/ then holds everything (RUNPATH $ORIGIN everywhere).
install(CODE "
  file(GET_RUNTIME_DEPENDENCIES
    LIBRARIES $<TARGET_FILE:RIAPCController> $<TARGET_FILE:PUMA560Plant>
    RESOLVED_DEPENDENCIES_VAR _deps UNRESOLVED_DEPENDENCIES_VAR _missing
    DIRECTORIES \"${_cmeel_prefix}/lib\"
    PRE_EXCLUDE_REGEXES \"^(ld-linux|linux-vdso|libc|libm|libstdc\\\\+\\\\+|libgcc_s|libdl|libpthread|librt)\\\\.so.*\"
    POST_EXCLUDE_REGEXES \"^/(lib|lib64|usr/lib|usr/lib64)/.*\")
  if(_missing)
    message(FATAL_ERROR \"native FMUs: unresolved libraries: \${_missing}\")
  endif()
  file(INSTALL \${_deps} DESTINATION \"\${CMAKE_INSTALL_PREFIX}/riapc/_fmu_bin\")
  message(STATUS \"native FMUs: bundled \${_deps}\")
")
# The C++ sources, shipped in the package as riapc/_native_src: `riapc build --platform win64` from an
# installed riapc cross-compiles them (native/fmu/cross, riapc.fmi.cross_build).  0.4 MB.
install(DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/../" DESTINATION riapc/_native_src
  PATTERN "__pycache__" EXCLUDE PATTERN "*.pyc" EXCLUDE)
message(STATUS "native FMUs: ${RIAPC_FMU_TARGETS} (-march=${RIAPC_FMU_ARCH}), installed into riapc/_fmu_bin")
