# hal_sim/: the simulation behind the HAL (laser head, robot pose feed,
# plate). Fixed memory and no heap, so it builds for the host and the target.
add_library(planecal_sim STATIC
  src/random.cc
  src/profile_sim.cc
  src/scene.cc
  src/cell.cc)
target_include_directories(planecal_sim PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(planecal_sim PUBLIC planecal PRIVATE planecal_test_warnings)
