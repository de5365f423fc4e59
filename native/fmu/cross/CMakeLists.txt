# The native FMU binaries for another platform (today: win64 with mingw-w64), a project of its own:
# the root CMakeLists.txt builds the host's binaries against libpinocchio_default.so, which exists
# for Linux only, so here Pinocchio is header-only (its templates compiled from the pin wheel's
# headers).  Configured by riapc.fmi.cross_build with the toolchain file of this folder:
#
#   cmake -S native/fmu/cross -B <build> -G Ninja -DCMAKE_TOOLCHAIN_FILE=native/fmu/cross/mingw-w64-x86_64.cmake \
#         -DRIAPC_CMEEL_PREFIX=<site-packages>/cmeel.prefix [-DRIAPC_CMEEL_INCLUDE=<a copy of its include/>]
#   cmake --build <build>      # -> <build>/fmu_bin/RIAPCController.dll, PUMA560Plant.dll
#
# The same sources and the same floating-point flags as native/fmu/CMakeLists.txt (x86-64-v2,
# -ffp-contract=off), linked with static libstdc++/libgcc/winpthread: each DLL imports only
# Windows system DLLs and exports the undecorated fmi2* and fmi3* names.
cmake_minimum_required(VERSION 3.18)
project(riapc_fmu_cross LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(RIAPC_CMEEL_PREFIX "" CACHE PATH "the pin wheel's site-packages/cmeel.prefix (Pinocchio's CMake files)")
set(RIAPC_CMEEL_INCLUDE "${RIAPC_CMEEL_PREFIX}/include" CACHE PATH
  "Pinocchio, Eigen, Boost headers: cmeel.prefix/include or a content-keyed copy of it (native/cmake/stage_headers.py)")
set(RIAPC_FMU_ARCH "x86-64-v2" CACHE STRING "-march= of the binaries")

get_filename_component(_native "${CMAKE_CURRENT_SOURCE_DIR}/../.." ABSOLUTE)  # native/
set(_inc "${RIAPC_CMEEL_INCLUDE}")
set(_pin_targets "${RIAPC_CMEEL_PREFIX}/lib/cmake/pinocchio/pinocchioTargets.cmake")
foreach(_f IN ITEMS "${_inc}/pinocchio/algorithm/aba-derivatives.hpp" "${_inc}/eigen3/Eigen/Core" "${_inc}/boost/version.hpp" "${_pin_targets}")
  if(NOT EXISTS "${_f}")
    message(FATAL_ERROR "riapc cross build: ${_f} is missing (RIAPC_CMEEL_PREFIX must be the site-packages/cmeel.prefix of the pin and cmeel-eigen wheels)")
  endif()
endforeach()
# The BOOST_MPL_* limits Pinocchio's headers need and its version (as the root CMakeLists.txt).
include("${_native}/cmake/pinocchio_export.cmake")
riapc_pinocchio_export("${RIAPC_CMEEL_PREFIX}" "riapc cross build" _pin_defs _pin_version)

# Flags of every object: the Linux FMUs' (native/fmu/CMakeLists.txt) plus what mingw needs.
# __FUNCSIG__: Pinocchio's headers take MSVC's macro on _WIN32; GCC's equivalent is __PRETTY_FUNCTION__.
set(_defs ${_pin_defs} "__FUNCSIG__=__PRETTY_FUNCTION__" EIGEN_MAX_ALIGN_BYTES=16 EIGEN_MAX_STATIC_ALIGN_BYTES=16
  EIGEN_MALLOC_ALREADY_ALIGNED=1 "PINOCCHIO_VERSION_BUILT=\"${_pin_version}\"" NOMINMAX)
set(_opts -march=${RIAPC_FMU_ARCH} -ffp-contract=off -Wall -Wextra -Wno-unused-parameter -Wno-maybe-uninitialized)

# Boost.Serialization's headers (included by Pinocchio's) mark a few inline functions
# __declspec(dllexport), which would export them from our DLLs next to the fmi2* functions: the
# static libraries below have their export directives (the objects' .drectve sections, which hold
# nothing else) removed after they are archived, so that only the FMI layer's fmi2* are exported.
function(riapc_no_exports target)
  add_custom_command(TARGET ${target} POST_BUILD COMMAND "${CMAKE_OBJCOPY}" --remove-section=.drectve "$<TARGET_FILE:${target}>"
    COMMENT "riapc cross build: no dllexport from ${target}" VERBATIM)
endfunction()

# The core (native/src), header-only Pinocchio (ABA and its derivatives: most of the build time).
add_library(riapc_cross_core STATIC
  ${_native}/src/model_io.cpp ${_native}/src/settings_io.cpp ${_native}/src/linearizer.cpp
  ${_native}/src/controller.cpp ${_native}/src/controller_n6.cpp ${_native}/src/controller_dynamic.cpp)
target_include_directories(riapc_cross_core PUBLIC ${_native}/include)
target_include_directories(riapc_cross_core SYSTEM PUBLIC "${_inc}" "${_inc}/eigen3")
target_compile_definitions(riapc_cross_core PUBLIC ${_defs})
target_compile_options(riapc_cross_core PRIVATE -O3 ${_opts})
riapc_no_exports(riapc_cross_core)

set(_fmu_src ${_native}/fmu/src)
# The FMI layer, compiled once for both binaries (fmi2_api.cpp, fmi3_api.cpp: the exported fmi2* and fmi3* functions).
add_library(riapc_cross_common OBJECT ${_fmu_src}/fmi2_api.cpp ${_fmu_src}/fmi3_api.cpp ${_fmu_src}/fmi3_support.cpp
  ${_fmu_src}/slave.cpp ${_fmu_src}/slave_checks.cpp ${_fmu_src}/slave_state.cpp ${_fmu_src}/slave_values.cpp ${_fmu_src}/resources.cpp
  ${_fmu_src}/resources_data.cpp)
target_include_directories(riapc_cross_common PRIVATE ${_native}/fmu/fmi2 ${_native}/fmu/fmi3 ${_fmu_src})
target_link_libraries(riapc_cross_common PRIVATE riapc_cross_core)
target_compile_options(riapc_cross_common PRIVATE -O2 ${_opts})
# The plant's model (Pinocchio's ABA under RK4), a library for the same reason as the core.
add_library(riapc_cross_plant STATIC ${_fmu_src}/plant.cpp)
target_include_directories(riapc_cross_plant PRIVATE ${_native}/fmu/fmi2 ${_fmu_src})
target_link_libraries(riapc_cross_plant PRIVATE riapc_cross_core)
target_compile_options(riapc_cross_plant PRIVATE -O2 ${_opts})
riapc_no_exports(riapc_cross_plant)

function(riapc_cross_fmu id)  # id = the modelIdentifier; ARGN = the model's own sources and libraries
  add_library(${id} SHARED $<TARGET_OBJECTS:riapc_cross_common> ${ARGN})
  target_include_directories(${id} PRIVATE ${_native}/fmu/fmi2 ${_fmu_src})
  target_link_libraries(${id} PRIVATE riapc_cross_core)
  target_compile_options(${id} PRIVATE -O2 ${_opts})
  # -static: libstdc++, libgcc and winpthread linked in; -s: no symbol table (half the size).  Exported:
  # the fmi2* and fmi3* functions only (FMI2_Export, FMI3_Export = __declspec(dllexport)), undecorated (x64 has one calling convention).
  target_link_options(${id} PRIVATE -static -s -Wl,--exclude-all-symbols -Wl,--no-undefined)
  set_target_properties(${id} PROPERTIES PREFIX "" OUTPUT_NAME "${id}"
    RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/fmu_bin" LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/fmu_bin")
endfunction()
riapc_cross_fmu(RIAPCController ${_fmu_src}/controller_slave.cpp)
riapc_cross_fmu(PUMA560Plant ${_fmu_src}/plant_slave.cpp)
target_link_libraries(PUMA560Plant PRIVATE riapc_cross_plant)
message(STATUS "riapc cross build: ${CMAKE_SYSTEM_NAME} ${CMAKE_CXX_COMPILER} (-march=${RIAPC_FMU_ARCH}), Pinocchio ${_pin_version} header-only from ${_inc}, defines ${_pin_defs}")
