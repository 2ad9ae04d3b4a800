# lib/: the freestanding core. Fixed-size Eigen and the freestanding standard
# library only; no heap, exceptions, RTTI or iostream.
add_library(planecal STATIC
  src/status.cc
  src/geometry.cc
  src/line_fit.cc
  src/engine.cc
  src/engine_line_directions.cc
  src/engine_refine.cc
  src/session.cc
  src/small_matrix.cc
  src/record.cc
  src/c_api.cc)
add_library(planecal::planecal ALIAS planecal)
configure_file(version.h.in ${PROJECT_BINARY_DIR}/include/planecal/version.h @ONLY)
target_include_directories(planecal PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_definitions(planecal PUBLIC ${PLANECAL_CONFIG_DEFINITIONS})
target_link_libraries(planecal PUBLIC planecal_eigen PRIVATE $<BUILD_INTERFACE:planecal_strict_warnings>)
install(TARGETS planecal planecal_eigen EXPORT planecal-targets)
install(DIRECTORY include/planecal DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES ${PROJECT_BINARY_DIR}/include/planecal/version.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/planecal)
target_compile_options(planecal PRIVATE -fno-exceptions -fno-rtti)
# The line fit's hot loop (AccumulateFrame) declares its sums a SIMD
# reduction: -fopenmp-simd honours the pragma (no OpenMP runtime involved),
# -fno-trapping-math lets the compiler compute both sides of its selects
# (the library never reads floating-point exception flags). Values are
# rounded exactly as before; only the order of the additions changes.
# Clang reports a declared SIMD loop it leaves scalar (as it does under the
# sanitizers) as a warning: the pragma permits vectorising, it does not
# require it.
set_source_files_properties(src/line_fit.cc PROPERTIES COMPILE_OPTIONS
  "-fopenmp-simd;-fno-trapping-math;$<$<CXX_COMPILER_ID:Clang>:-Wno-pass-failed>")
# Per-function stack use and the call graph, for scripts/stack (GCC only).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(planecal PRIVATE -fstack-usage -fcallgraph-info=su)
endif()
