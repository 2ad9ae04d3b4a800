# planecal: hand-eye calibration of a laser line profiler from a flat plate.
cmake_minimum_required(VERSION 3.25)
project(planecal VERSION 0.1.0 LANGUAGES C CXX ASM)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_C_STANDARD 11)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

if(CMAKE_CROSSCOMPILING)
  set(PLANECAL_TARGET_BUILD ON)
else()
  set(PLANECAL_TARGET_BUILD OFF)
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

# The compile-time configuration a firmware sets (lib/include/planecal/
# config.h says what each means and checks its range with static_assert).
# They are public compile definitions of planecal, so every translation unit
# that includes planecal's headers, here or in an installed consumer, sees
# the values the library was built with.
# A Cortex-M defaults to 128 captures (1.7x the seed protocol's 77; the
# library then fits 24 KiB of RAM, docs/performance.md), a host to 256;
# config.h makes the same choice for builds without this file. Calibration
# from motion is an option on a Cortex-M (20 KB of flash, 2.2 KB of RAM:
# PLANECAL_MAX_SWEEPS=32, as the cortex-m4f preset builds), on by default
# on a host.
# The pose history: 16 samples on a Cortex-M without sweeps; with them a
# session's still test looks 12 ms either side of a profile, which takes
# 25 samples of a 1 kHz feed: 32 there (64 on a host).
if(PLANECAL_TARGET_BUILD)
  set(planecal_default_captures 128)
  set(planecal_default_sweeps 0)
else()
  set(planecal_default_captures 256)
  set(planecal_default_sweeps 64)
endif()
set(PLANECAL_MAX_CAPTURES ${planecal_default_captures} CACHE STRING "Captures an engine holds")
set(PLANECAL_MAX_SWEEPS ${planecal_default_sweeps} CACHE STRING
  "Of the captures, how many may be sweeps (calibration from motion); 0 compiles it out")
if(NOT PLANECAL_TARGET_BUILD)
  set(planecal_default_history 64)
elseif(PLANECAL_MAX_SWEEPS GREATER 0)
  set(planecal_default_history 32)
else()
  set(planecal_default_history 16)
endif()
set(PLANECAL_MAX_STATIONS 16 CACHE STRING "Plate placements an engine holds")
set(PLANECAL_MAX_DH_JOINTS 7 CACHE STRING "Joints of a DH pose feed")
set(PLANECAL_MAX_PROFILE_POINTS 4096 CACHE STRING "Points in one profile")
# Empty: the default above, which follows PLANECAL_MAX_SWEEPS when that
# changes in an existing build.
set(PLANECAL_POSE_HISTORY "" CACHE STRING
  "Pose samples a session keeps for late profiles and the sweeps' still test (empty: 16 on a Cortex-M, 32 with sweeps, 64 on a host)")
if(PLANECAL_POSE_HISTORY STREQUAL "")
  set(planecal_pose_history ${planecal_default_history})
else()
  set(planecal_pose_history ${PLANECAL_POSE_HISTORY})
endif()
set(PLANECAL_ROBUST_SUBSAMPLE 128 CACHE STRING "Points the robust line fit's consensus search draws")
set(PLANECAL_ROBUST_HYPOTHESES 32 CACHE STRING "Line hypotheses the robust fit tries")
set(PLANECAL_CONFIG_DEFINITIONS
  PLANECAL_MAX_CAPTURES=${PLANECAL_MAX_CAPTURES}
  PLANECAL_MAX_SWEEPS=${PLANECAL_MAX_SWEEPS}
  PLANECAL_MAX_STATIONS=${PLANECAL_MAX_STATIONS}
  PLANECAL_MAX_DH_JOINTS=${PLANECAL_MAX_DH_JOINTS}
  PLANECAL_MAX_PROFILE_POINTS=${PLANECAL_MAX_PROFILE_POINTS}
  PLANECAL_POSE_HISTORY=${planecal_pose_history}
  PLANECAL_ROBUST_SUBSAMPLE=${PLANECAL_ROBUST_SUBSAMPLE}
  PLANECAL_ROBUST_HYPOTHESES=${PLANECAL_ROBUST_HYPOTHESES})

# Every EIGEN_* setting lives here, once, so that all translation units agree
# on the layout of fixed-size types.
# On the targets Eigen unrolls no loops (EIGEN_UNROLLING_LIMIT=0): fully
# unrolled fixed-size expressions cost 17 KB of the M4F's flash at -Os
# (docs/performance.md); the host keeps Eigen's default (empty: unset).
if(PLANECAL_TARGET_BUILD)
  set(planecal_default_unrolling 0)
else()
  set(planecal_default_unrolling "")
endif()
set(PLANECAL_EIGEN_UNROLLING_LIMIT "${planecal_default_unrolling}" CACHE STRING
  "EIGEN_UNROLLING_LIMIT for every unit that includes planecal (empty: Eigen's default)")
add_library(planecal_eigen INTERFACE)
target_link_libraries(planecal_eigen INTERFACE Eigen3::Eigen)
target_compile_definitions(planecal_eigen INTERFACE
  EIGEN_MAX_STATIC_ALIGN_BYTES=0
  EIGEN_NO_MALLOC
  EIGEN_NO_IO
  EIGEN_DONT_PARALLELIZE
  $<$<NOT:$<STREQUAL:${PLANECAL_EIGEN_UNROLLING_LIMIT},>>:EIGEN_UNROLLING_LIMIT=${PLANECAL_EIGEN_UNROLLING_LIMIT}>)

# Warnings for code we own that must be freestanding-clean (lib/, port/).
add_library(planecal_strict_warnings INTERFACE)
target_compile_options(planecal_strict_warnings INTERFACE
  -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Werror
  $<$<BOOL:${PLANECAL_ARM_SINGLE_PRECISION_FPU}>:-Wdouble-promotion>)

# Warnings for tests and host tools.
add_library(planecal_test_warnings INTERFACE)
target_compile_options(planecal_test_warnings INTERFACE -Wall -Wextra -Werror)

add_subdirectory(lib)
add_subdirectory(port)
add_subdirectory(hal_sim)

# libFuzzer targets: the "fuzz" preset (clang), run by scripts/fuzz.
option(PLANECAL_BUILD_FUZZ "Build the libFuzzer targets (clang)" OFF)
if(PLANECAL_BUILD_FUZZ AND NOT PLANECAL_TARGET_BUILD)
  add_subdirectory(tests/fuzz)
endif()

# find_package(planecal CONFIG): the targets of lib/, port/ and hal_sim/
# under the planecal:: namespace, with Eigen found by the config file.
configure_package_config_file(cmake/planecal-config.cmake.in
  ${PROJECT_BINARY_DIR}/planecal-config.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/planecal)
write_basic_package_version_file(${PROJECT_BINARY_DIR}/planecal-config-version.cmake
  COMPATIBILITY SameMinorVersion)
install(EXPORT planecal-targets NAMESPACE planecal:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/planecal)
install(FILES ${PROJECT_BINARY_DIR}/planecal-config.cmake ${PROJECT_BINARY_DIR}/planecal-config-version.cmake
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/planecal)

include(CTest)
if(BUILD_TESTING)
  add_subdirectory(tests)
endif()
