# riapc._native: the compiled controller core (docs/native.md).  Built by scikit-build-core inside
# `pip install .`; Pinocchio, Eigen and Boost come from the pin / cmeel-eigen wheels (build
# requirements, the same versions as at run time), nanobind from PyPI.
cmake_minimum_required(VERSION 3.18)
project(riapc_native LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

# Instruction set of the algebra: "auto" (default) = x86-64-v3 if the building CPU has AVX2 and
# FMA (see below), else x86-64-v2, else the compiler's default; or any -march= value, e.g.
# -Ccmake.define.RIAPC_ARCH=native for this CPU only, x86-64 for the oldest CPUs, "none".  Eigen's
# memory model is pinned to the pin wheel's whatever the ISA (see EIGEN_MALLOC_ALREADY_ALIGNED).
set(RIAPC_ARCH "auto" CACHE STRING "-march= value for the native core (auto, native, x86-64-v3, x86-64-v2, x86-64, none)")

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

# ---- stable copies of the build requirements' headers (docs/native.md, "Rebuilds"): pip builds in
# a new temporary environment each time (/tmp/pip-build-env-XXXX, with new file times), so that
# compile commands naming its include folders would change and ninja would recompile everything in
# a kept build folder (tool.scikit-build.build-dir).  The headers (and nanobind's sources) are
# compiled from a copy in the build folder instead, keyed by their content (the wheels' RECORD
# hashes): the same requirements give the same paths and timestamps; other ones another copy.
# auto (default): only for a temporary build environment (not for --no-build-isolation in a venv).
set(RIAPC_STABLE_HEADERS "auto" CACHE STRING "Compile against content-keyed copies of nanobind and the cmeel headers in the build folder (auto, ON, OFF)")
include("${CMAKE_CURRENT_SOURCE_DIR}/native/cmake/pinocchio_export.cmake")
function(riapc_stage src name out)
  if(NOT RIAPC_STABLE_HEADERS)
    set(${out} "${src}" PARENT_SCOPE)
    return()
  endif()
  set(_auto)
  if(RIAPC_STABLE_HEADERS STREQUAL "auto")
    set(_auto --auto)
  endif()
  execute_process(
    COMMAND "${Python_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/native/cmake/stage_headers.py" ${_auto} "${src}"
            "${CMAKE_BINARY_DIR}/_deps" "${name}"
    OUTPUT_VARIABLE _dir OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _status)
  if(NOT _status EQUAL 0 OR NOT IS_DIRECTORY "${_dir}")
    message(FATAL_ERROR "riapc._native: could not copy ${src} into ${CMAKE_BINARY_DIR}/_deps (configure with -DRIAPC_STABLE_HEADERS=OFF to compile against it in place)")
  endif()
  set(${out} "${_dir}" PARENT_SCOPE)
endfunction()

# ---- nanobind (a build requirement)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE _nb_cmake_dir OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _nb_status)
if(NOT _nb_status EQUAL 0)
  message(FATAL_ERROR "riapc._native: nanobind is missing from the build environment (pip install nanobind)")
endif()
get_filename_component(_nb_package "${_nb_cmake_dir}" DIRECTORY)
riapc_stage("${_nb_package}" nanobind _nb_package)
set(nanobind_DIR "${_nb_package}/cmake" CACHE PATH "nanobind's CMake files (riapc_stage)" FORCE)
find_package(nanobind CONFIG REQUIRED)

# ---- Pinocchio, Eigen, Boost from the cmeel wheels (pin, cmeel-eigen)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE _cmeel_prefix OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _cmeel_status)
if(NOT _cmeel_status EQUAL 0 OR NOT EXISTS "${_cmeel_prefix}/lib/cmake/pinocchio")
  message(FATAL_ERROR
    "riapc._native: Pinocchio's C++ library and CMake files were not found (expected the pin wheel's "
    "cmeel.prefix/lib/cmake/pinocchio, got '${_cmeel_prefix}'); the build needs pin and cmeel-eigen "
    "(build requirements in pyproject.toml)")
endif()
list(PREPEND CMAKE_PREFIX_PATH "${_cmeel_prefix}")
find_package(Eigen3 3.4 CONFIG)
if(NOT Eigen3_FOUND)
  message(FATAL_ERROR "riapc._native: Eigen 3.4 headers not found in ${_cmeel_prefix} (the cmeel-eigen wheel)")
endif()
# Pinocchio's own CMake config wants every optional dependency's CMake files (urdfdom_headers,
# coal, OpenMP...), which the wheels do not all ship; the core needs only the headers, the
# compile definitions of the pinocchio_headers target (BOOST_MPL_* limits, read from Pinocchio's
# export file so that they stay in sync) and libpinocchio_default.so with its explicit template
# instantiations (so that computeABADerivatives is linked, not recompiled: 23 s vs 3.5 min).
set(_pin_targets "${_cmeel_prefix}/lib/cmake/pinocchio/pinocchioTargets.cmake")
set(_pin_lib "${_cmeel_prefix}/lib/libpinocchio_default.so")
set(_pin_header "${_cmeel_prefix}/include/pinocchio/algorithm/aba-derivatives.hpp")
foreach(_f IN ITEMS "${_pin_targets}" "${_pin_lib}" "${_pin_header}")
  if(NOT EXISTS "${_f}")
    message(FATAL_ERROR "riapc._native: ${_f} is missing (the pin wheel ships it; reinstall pin)")
  endif()
endforeach()
riapc_pinocchio_export("${_cmeel_prefix}" "riapc._native" _pin_defs pinocchio_VERSION)  # native/cmake/pinocchio_export.cmake
riapc_stage("${_cmeel_prefix}/include" cmeel-include _cmeel_include)  # Pinocchio, Eigen, Boost headers
if(NOT EXISTS "${_cmeel_include}/eigen3/Eigen/Core")
  message(FATAL_ERROR "riapc._native: ${_cmeel_include}/eigen3/Eigen/Core is missing (the cmeel-eigen wheel)")
endif()
set_target_properties(Eigen3::Eigen PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_cmeel_include}/eigen3")
add_library(riapc_pinocchio SHARED IMPORTED)
set_target_properties(riapc_pinocchio PROPERTIES
  IMPORTED_LOCATION "${_pin_lib}"
  INTERFACE_INCLUDE_DIRECTORIES "${_cmeel_include}"
  INTERFACE_SYSTEM_INCLUDE_DIRECTORIES "${_cmeel_include}"
  INTERFACE_COMPILE_DEFINITIONS "PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION;${_pin_defs}")
target_link_libraries(riapc_pinocchio INTERFACE Eigen3::Eigen)
message(STATUS "riapc._native: Pinocchio ${pinocchio_VERSION} (${_pin_lib}), Eigen ${Eigen3_VERSION}, headers ${_cmeel_include}, defines ${_pin_defs}")

# ---- the core (riapc_core, a static library also linked by the native FMUs) and the module
# riapc._native: native/CMakeLists.txt, in its own build subfolder (see there why).
add_subdirectory(native)

# ---- the native FMUs of issue 13 (native/fmu/CMakeLists.txt, owned by the native FMU work): their
# binaries are built here too, so that `pip install .` installs them into riapc/_fmu_bin.
option(RIAPC_BUILD_FMU "Build the native FMU binaries (native/fmu)" ON)
if(RIAPC_BUILD_FMU AND EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/native/fmu/CMakeLists.txt")
  add_subdirectory(native/fmu)
endif()
