# The demo program, built for the host and for each Cortex-M image.
add_executable(planecal_demo demo_main.cc)
target_link_libraries(planecal_demo PRIVATE planecal planecal_sim planecal_test_warnings)
if(PLANECAL_TARGET_BUILD)
  target_link_libraries(planecal_demo PRIVATE planecal_port_cortex_m_stdio)
  set_target_properties(planecal_demo PROPERTIES SUFFIX .elf)
else()
  target_link_libraries(planecal_demo PRIVATE planecal_port_host)
endif()
