# lib/: the freestanding core. Fixed-size Eigen and the freestanding standard
# library only; no heap, exceptions, RTTI or iostream.
#
# Two targets, one folder per concern:
#   planecal_math  core/ (status, span, config, geometry, small dense
#                  routines), fitting/ (the line fit), engine/ (closed form,
#                  initialiser, refinement). It cannot see the HAL: its include
#                  path holds no session-layer header, so a HAL include in the
#                  math is a build error.
#   planecal       session/ (HAL, session, C API) and storage/ (the power-safe
#                  record), linking the math.
# Users include "planecal/..." from either; an installed tree merges them.
set(planecal_math_includes core/include fitting/include engine/include)
set(planecal_layer_includes session/include storage/include)

add_library(planecal_math STATIC
  core/src/status.cc
  core/src/geometry.cc
  core/src/small_matrix.cc
  fitting/src/line_fit.cc
  engine/src/engine.cc
  engine/src/engine_line_directions.cc
  engine/src/engine_refine.cc
  engine/src/engine_predict.cc
  engine/src/plan.cc)
add_library(planecal::math ALIAS planecal_math)
foreach(dir IN LISTS planecal_math_includes)
  target_include_directories(planecal_math PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/${dir}>)
endforeach()
target_include_directories(planecal_math
  PUBLIC $<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
  PRIVATE core/src)
target_compile_definitions(planecal_math PUBLIC ${PLANECAL_CONFIG_DEFINITIONS})
target_link_libraries(planecal_math PUBLIC planecal_eigen PRIVATE $<BUILD_INTERFACE:planecal_strict_warnings>)
set_target_properties(planecal_math PROPERTIES EXPORT_NAME math)

add_library(planecal STATIC
  session/src/session.cc
  session/src/c_api.cc
  storage/src/record.cc)
add_library(planecal::planecal ALIAS planecal)
foreach(dir IN LISTS planecal_layer_includes)
  target_include_directories(planecal PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/${dir}>)
endforeach()
target_link_libraries(planecal PUBLIC planecal_math PRIVATE $<BUILD_INTERFACE:planecal_strict_warnings>)

configure_file(version.h.in ${PROJECT_BINARY_DIR}/include/planecal/version.h @ONLY)
install(TARGETS planecal planecal_math planecal_eigen EXPORT planecal-targets)
foreach(dir IN LISTS planecal_math_includes planecal_layer_includes)
  install(DIRECTORY ${dir}/planecal DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
endforeach()
install(FILES ${PROJECT_BINARY_DIR}/include/planecal/version.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/planecal)

foreach(target planecal_math planecal)
  # -fno-math-errno: the library never reads errno, so a square root is the
  # instruction alone (with errno, every call site also tests for a negative
  # argument and calls libm's sqrtf to set it: about a kilobyte of a
  # Cortex-M image). Results are the same.
  target_compile_options(${target} PRIVATE -fno-exceptions -fno-rtti -fno-math-errno)
  # Per-function stack use and the call graph, for scripts/stack_bound.py (GCC only).
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    target_compile_options(${target} PRIVATE -fstack-usage -fcallgraph-info=su)
  endif()
endforeach()
# The line fit's hot loop (AccumulateFrame) declares its sums a SIMD
# reduction: -fopenmp-simd honours the pragma (no OpenMP runtime involved),
# -fno-trapping-math lets the compiler compute both sides of its selects
# (the library never reads floating-point exception flags). Values are
# rounded exactly as before; only the order of the additions changes.
# Clang reports a declared SIMD loop it leaves scalar (as it does under the
# sanitizers) as a warning: the pragma permits vectorising, it does not
# require it.
set_source_files_properties(fitting/src/line_fit.cc PROPERTIES COMPILE_OPTIONS
  "-fopenmp-simd;-fno-trapping-math;$<$<CXX_COMPILER_ID:Clang>:-Wno-pass-failed>")
