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

# Every EIGEN_* setting lives here, once, so that all translation units agree
# on the layout of fixed-size types.
add_library(planecal_eigen INTERFACE)
target_link_libraries(planecal_eigen INTERFACE Eigen3::Eigen)
target_compile_definitions(planecal_eigen INTERFACE
  EIGEN_MAX_STATIC_ALIGN_BYTES=0
  EIGEN_NO_MALLOC
  EIGEN_NO_IO
  EIGEN_DONT_PARALLELIZE)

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

include(CTest)
if(BUILD_TESTING)
  add_subdirectory(tests)
endif()
