# hal_sim/: the simulation behind the HAL (laser head, robot pose feed,
# plate). Fixed memory and no heap, so it builds for the host and the target.
add_library(planecal_sim STATIC
  src/random.cc
  src/profile_sim.cc
  src/scene.cc
  src/sphere_sim.cc
  src/sweep_sim.cc
  src/cell.cc)
add_library(planecal::sim ALIAS planecal_sim)
set_target_properties(planecal_sim PROPERTIES EXPORT_NAME sim UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 3)
target_include_directories(planecal_sim PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(planecal_sim PUBLIC planecal PRIVATE $<BUILD_INTERFACE:planecal_test_warnings>)
install(TARGETS planecal_sim EXPORT planecal-targets)
install(DIRECTORY include/planecal_sim DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})

# The scripted test doubles alone (planecal_sim/scripted.h, header-only), for
# programs that need no simulation: the fuzz build links this instead of
# compiling the simulation's sources.
add_library(planecal_sim_scripted INTERFACE)
target_include_directories(planecal_sim_scripted INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(planecal_sim_scripted INTERFACE planecal)
