# The native core riapc_core and the module riapc._native, added by the root CMakeLists.txt
# (add_subdirectory(native), after the Pinocchio/Eigen/nanobind targets).  Their objects are in
# <build>/native/CMakeFiles: scikit-build-core clears the top-level CMakeFiles/ (and the cache) of a
# kept build folder when pip's isolated build environment is new, and the objects here are kept,
# so that ninja recompiles only what changed (docs/native.md, "Rebuilds").

# ---- the core: a static library (also what the native FMU of issue 13 links), then the module
add_library(riapc_core STATIC
  src/model_io.cpp
  src/settings_io.cpp
  src/linearizer.cpp
  src/controller.cpp
  src/controller_n6.cpp
  src/controller_dynamic.cpp)
target_include_directories(riapc_core PUBLIC include)
target_link_libraries(riapc_core PUBLIC riapc_pinocchio)
# Eigen's memory model must be the pin wheel's (built for baseline x86-64: 16-byte alignment, plain
# malloc), whatever -march says: objects cross into libpinocchio_default.so (a Model built here is
# freed there and back).  Without EIGEN_MALLOC_ALREADY_ALIGNED an AVX build uses Eigen's
# "handmade" 32-byte aligned malloc and frees the library's plain-malloc blocks with it (crash).
target_compile_definitions(riapc_core PUBLIC EIGEN_MAX_ALIGN_BYTES=16 EIGEN_MAX_STATIC_ALIGN_BYTES=16
  EIGEN_MALLOC_ALREADY_ALIGNED=1 PINOCCHIO_VERSION_BUILT="${pinocchio_VERSION}")
set_target_properties(riapc_core PROPERTIES POSITION_INDEPENDENT_CODE ON UNITY_BUILD ON UNITY_BUILD_MODE GROUP)
# The two units that include Pinocchio's headers compile as one (the headers are most of their time).
set_source_files_properties(src/model_io.cpp src/linearizer.cpp PROPERTIES UNITY_GROUP pinocchio)
target_compile_options(riapc_core PRIVATE -O3 -Wall -Wextra -Wno-unused-parameter -Wno-maybe-uninitialized)
if(RIAPC_ARCH STREQUAL "auto")
  # x86-64-v3 (AVX2 + FMA, every x86 CPU since 2013-2015) when the building CPU has it: as fast as
  # -march=native (AVX-512) on the 12x12 products here (0.31 vs 0.32 us per doubling, measured) and
  # portable; else x86-64-v2 (SSE4.2), else the compiler's default.
  include(CheckCXXSourceRuns)
  set(CMAKE_REQUIRED_FLAGS "-march=x86-64-v3")
  check_cxx_source_runs("int main() { __builtin_cpu_init(); return __builtin_cpu_supports(\"avx2\") && __builtin_cpu_supports(\"fma\") ? 0 : 1; }" _riapc_has_v3)
  unset(CMAKE_REQUIRED_FLAGS)
  if(_riapc_has_v3)
    set(RIAPC_ARCH "x86-64-v3")
  else()
    set(CMAKE_REQUIRED_FLAGS "-march=x86-64-v2")
    check_cxx_source_runs("int main() { __builtin_cpu_init(); return __builtin_cpu_supports(\"sse4.2\") ? 0 : 1; }" _riapc_has_v2)
    unset(CMAKE_REQUIRED_FLAGS)
    set(RIAPC_ARCH "none")
    if(_riapc_has_v2)
      set(RIAPC_ARCH "x86-64-v2")
    endif()
  endif()
endif()
message(STATUS "riapc._native: -march=${RIAPC_ARCH}")
if(NOT RIAPC_ARCH STREQUAL "none")
  include(CheckCXXCompilerFlag)
  check_cxx_compiler_flag("-march=${RIAPC_ARCH}" _riapc_arch_ok)
  if(NOT _riapc_arch_ok)
    message(FATAL_ERROR "riapc._native: the compiler does not accept -march=${RIAPC_ARCH} (set RIAPC_ARCH)")
  endif()
  target_compile_options(riapc_core PUBLIC "-march=${RIAPC_ARCH}")
endif()

nanobind_add_module(_native NB_STATIC NOSTRIP python/bindings.cpp)  # symbols kept: readable profiles and backtraces
target_link_libraries(_native PRIVATE riapc_core)
# riapc._native.Plant (issue 22): the native plant FMU's plant.cpp, compiled here from the same source
# (the pythonfmu plant slave steps it).  -ffp-contract=off as in native/fmu: no fused multiply-add,
# so that its RK4 equals riapc.model.plant.Plant's to the bit (tests/test_native_plant.py).
target_sources(_native PRIVATE python/plant_bindings.cpp fmu/src/plant.cpp)
target_include_directories(_native PRIVATE fmu/src)
set_source_files_properties(python/plant_bindings.cpp fmu/src/plant.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")
target_compile_definitions(_native PRIVATE RIAPC_ARCH="${RIAPC_ARCH}")
# libpinocchio_default.so (and the Boost it needs) live in site-packages/cmeel.prefix/lib; the
# module is installed as site-packages/riapc/_native*.so.
set_target_properties(_native PROPERTIES INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib" BUILD_RPATH "${_cmeel_prefix}/lib")
install(TARGETS _native LIBRARY DESTINATION riapc)
