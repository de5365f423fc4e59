# CMake toolchain file: Windows x86-64 binaries from Linux with mingw-w64, posix thread model
# (Debian/Ubuntu: apt-get install g++-mingw-w64-x86-64-posix). Used by native/fmu/cross/CMakeLists.txt
# through riapc.fmi.cross_build (docs/native_fmu.md, "win64").
set(CMAKE_SYSTEM_NAME Windows)
set(CMAKE_SYSTEM_PROCESSOR x86_64)
set(RIAPC_MINGW_PREFIX "x86_64-w64-mingw32" CACHE STRING "mingw-w64 target triplet")
set(CMAKE_C_COMPILER "${RIAPC_MINGW_PREFIX}-gcc-posix")
set(CMAKE_CXX_COMPILER "${RIAPC_MINGW_PREFIX}-g++-posix")
set(CMAKE_RC_COMPILER "${RIAPC_MINGW_PREFIX}-windres")
# Headers and libraries of the target only from the mingw-w64 sysroot and the folders we name.
set(CMAKE_FIND_ROOT_PATH "/usr/${RIAPC_MINGW_PREFIX}")
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
