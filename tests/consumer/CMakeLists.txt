# A firmware team's own project using planecal: either the installed package
# (find_package, the default) or the vendored source (add_subdirectory with
# -DPLANECAL_SOURCE_DIR=...). Builds for the host or, with the project's
# Cortex-M toolchain file, for the M4F. Driven by tests/consumer/run.sh.
cmake_minimum_required(VERSION 3.25)
project(planecal_consumer LANGUAGES C CXX ASM)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

set(PLANECAL_SOURCE_DIR "" CACHE PATH "planecal's source tree to vendor; empty: find_package")
if(PLANECAL_SOURCE_DIR)
  set(BUILD_TESTING OFF CACHE BOOL "" FORCE)
  add_subdirectory(${PLANECAL_SOURCE_DIR} planecal EXCLUDE_FROM_ALL)
else()
  find_package(planecal 0.1 CONFIG REQUIRED)
  message(STATUS "planecal ${planecal_VERSION} from ${planecal_DIR}")
endif()

add_executable(consumer main.cc)
target_compile_options(consumer PRIVATE -Wall -Wextra -Werror)
target_link_libraries(consumer PRIVATE planecal::planecal planecal::sim)
if(CMAKE_CROSSCOMPILING)
  target_link_libraries(consumer PRIVATE planecal::port_cortex_m_stdio)
  set_target_properties(consumer PROPERTIES SUFFIX .elf)
else()
  target_link_libraries(consumer PRIVATE planecal::port_host)
endif()
