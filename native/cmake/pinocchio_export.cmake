# What both builds read from the pin wheel's Pinocchio CMake export (the root CMakeLists.txt for the
# module and the Linux FMUs, native/fmu/cross/CMakeLists.txt for the win64 FMUs): the compile
# definitions of the pinocchio_headers target (the BOOST_MPL_* limits, so that they stay in sync with
# the wheel) and the package version.
#
#   riapc_pinocchio_export(<cmeel.prefix> <who> <defs_var> <version_var>)
#
# <who> starts the fatal error messages ("riapc._native", "riapc cross build").
function(riapc_pinocchio_export prefix who defs_var version_var)
  set(_targets "${prefix}/lib/cmake/pinocchio/pinocchioTargets.cmake")
  set(_config_version "${prefix}/lib/cmake/pinocchio/pinocchioConfigVersion.cmake")
  foreach(_f IN ITEMS "${_targets}" "${_config_version}")
    if(NOT EXISTS "${_f}")
      message(FATAL_ERROR "${who}: ${_f} is missing (the pin wheel ships it; reinstall pin)")
    endif()
  endforeach()
  file(STRINGS "${_targets}" _defs REGEX "INTERFACE_COMPILE_DEFINITIONS \"BOOST_MPL")
  string(REGEX REPLACE ".*INTERFACE_COMPILE_DEFINITIONS \"([^\"]*)\".*" "\\1" _defs "${_defs}")
  string(REPLACE "\\;" ";" _defs "${_defs}")
  if(NOT _defs MATCHES "BOOST_MPL_LIMIT_LIST_SIZE")
    message(FATAL_ERROR "${who}: could not read Pinocchio's compile definitions from ${_targets}")
  endif()
  file(STRINGS "${_config_version}" _version REGEX "set\\(PACKAGE_VERSION \"[0-9]")
  string(REGEX REPLACE ".*PACKAGE_VERSION \"([^\"]*)\".*" "\\1" _version "${_version}")
  if(NOT _version MATCHES "^[0-9]")
    message(FATAL_ERROR "${who}: could not read Pinocchio's version from ${_config_version}")
  endif()
  set(${defs_var} "${_defs}" PARENT_SCOPE)
  set(${version_var} "${_version}" PARENT_SCOPE)
endfunction()
