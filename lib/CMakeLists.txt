# lib/: the freestanding core. Fixed-size Eigen and the freestanding standard
# library only; no heap, exceptions, RTTI or iostream.
add_library(planecal STATIC
  src/status.cc
  src/geometry.cc
  src/line_fit.cc
  src/engine.cc
  src/session.cc
  src/record.cc
  src/c_api.cc)
target_include_directories(planecal PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(planecal PUBLIC planecal_eigen PRIVATE planecal_strict_warnings)
target_compile_options(planecal PRIVATE -fno-exceptions -fno-rtti)
# Per-function stack use and the call graph, for scripts/stack (GCC only).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(planecal PRIVATE -fstack-usage -fcallgraph-info=su)
endif()
