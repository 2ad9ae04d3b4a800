# Tests: the freestanding sources run on the host (GoogleTest, sanitizers)
# and, unchanged, in the Cortex-M images under QEMU.
set(PLANECAL_PRIVATE_INCLUDES ${PROJECT_SOURCE_DIR}/lib/core/src ${PROJECT_SOURCE_DIR}/lib/engine/src)
set(PLANECAL_FREESTANDING_TESTS
  lib/status_test.cc
  lib/geometry_test.cc
  lib/line_fit_test.cc
  lib/line_fit_adversarial_test.cc
  lib/plan_test.cc
  lib/engine_test.cc
  lib/session_test.cc
  lib/cell_session_test.cc
  lib/record_test.cc
  lib/small_matrix_test.cc
  lib/engine_jacobian_test.cc)
list(TRANSFORM PLANECAL_FREESTANDING_TESTS PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/)

if(NOT PLANECAL_TARGET_BUILD)
  find_package(GTest REQUIRED)
  include(GoogleTest)

  add_executable(planecal_tests ${PLANECAL_FREESTANDING_TESTS})
  # The library's private folders for the tests of internal routines
  # (small_matrix.h, engine_terms.h).
  target_include_directories(planecal_tests PRIVATE support ${PLANECAL_PRIVATE_INCLUDES})
  target_compile_definitions(planecal_tests PRIVATE PTEST_HOST=1)
  target_link_libraries(planecal_tests PRIVATE planecal planecal_sim planecal_port_host GTest::gtest_main
    planecal_test_warnings)
  gtest_discover_tests(planecal_tests DISCOVERY_TIMEOUT 60)
  # The freestanding tests compile four sources a unit (each parses gtest,
  # Eigen and the library's headers once): 17 % fewer CPU seconds than one
  # a file, three units for the two cores.
  set_target_properties(planecal_tests PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 4)

  add_executable(alloc_count_test host/alloc_count_test.cc)
  target_link_libraries(alloc_count_test PRIVATE planecal planecal_port_host GTest::gtest_main
    planecal_test_warnings)
  target_link_options(alloc_count_test PRIVATE
    -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc)
  gtest_discover_tests(alloc_count_test DISCOVERY_TIMEOUT 60)
else()
  set(run ${PLANECAL_QEMU_RUNNER} ${PLANECAL_QEMU_MACHINE} ${PLANECAL_TARGET_CPU})
  set(expect ${CMAKE_CURRENT_SOURCE_DIR}/harness/expect_exit.sh)

  function(planecal_target_image name)
    add_executable(${name} ${ARGN})
    target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support ${PLANECAL_PRIVATE_INCLUDES})
    target_link_libraries(${name} PRIVATE planecal planecal_sim planecal_port_cortex_m_stdio planecal_test_warnings)
    set_target_properties(${name} PROPERTIES SUFFIX .elf)
  endfunction()

  # The freestanding tests, compiled once, in two images that each run half
  # of them (PTEST_SHARD of PTEST_SHARDS, support/target_main.cc deals them):
  # QEMU runs on one core, and one image was the last minute of the preset's
  # tests. A high cost makes ctest start them first.
  add_library(target_test_objects OBJECT ${PLANECAL_FREESTANDING_TESTS})
  set_target_properties(target_test_objects PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 4)  # as planecal_tests
  target_include_directories(target_test_objects PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support ${PLANECAL_PRIVATE_INCLUDES})
  target_link_libraries(target_test_objects PRIVATE planecal planecal_sim planecal_test_warnings)
  set(target_test_shards 2)
  math(EXPR last_shard "${target_test_shards} - 1")
  foreach(shard RANGE ${last_shard})
    planecal_target_image(target_tests_${shard} $<TARGET_OBJECTS:target_test_objects> support/target_main.cc)
    target_compile_definitions(target_tests_${shard} PRIVATE PTEST_SHARD=${shard} PTEST_SHARDS=${target_test_shards})
    # Exit 0 alone is not enough: the runner must also report tests run.
    add_test(NAME target_tests_${shard}
      COMMAND ${expect} 0 "^[1-9][0-9]* passed, 0 failed$" ${run} 300 $<TARGET_FILE:target_tests_${shard}>)
    set_tests_properties(target_tests_${shard} PROPERTIES COST 1000)
  endforeach()

  find_package(Python3 REQUIRED COMPONENTS Interpreter)
  # Instruction counts (scripts/target-bench): the image under QEMU's
  # instruction counting, held to the budgets beside the script (10 %).
  planecal_target_image(target_bench bench/target_bench.cc)
  # The same image fitting only the float profiles of 3,200 points, for
  # scripts/target-profile (where the instructions go, function by function).
  planecal_target_image(target_profile bench/target_bench.cc)
  target_compile_definitions(target_profile PRIVATE PLANECAL_BENCH_PROFILE_FIT=1)
  add_test(NAME target_bench_budget
    COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/scripts/target_bench.py
      --core ${PLANECAL_BENCH_CORE} --machine ${PLANECAL_QEMU_MACHINE} --cpu ${PLANECAL_TARGET_CPU}
      --image $<TARGET_FILE:target_bench> --budgets ${PROJECT_SOURCE_DIR}/scripts/target-bench-budgets.json)

  # The demo firmware (session, HAL, engine) on the emulated core; its sweep
  # session calibrates, or is refused where sweeps are compiled out.
  if(PLANECAL_MAX_SWEEPS EQUAL 0)
    set(demo_sweep_line "^sweeps: compiled out .* refused: capacity_exceeded")
  else()
    set(demo_sweep_line "^sweeps: error [0-9.]+ deg")
  endif()
  add_test(NAME demo_firmware
    COMMAND ${expect} 0 "${demo_sweep_line}" ${run} 300 $<TARGET_FILE:planecal_demo>)
  set_tests_properties(demo_firmware PROPERTIES COST 500)

  # Worst-case stack of every public entry point from GCC's call graph
  # (scripts/stack_bound.py, docs/reliability.md), held to a budget.
  set(PLANECAL_STACK_BUDGET 4096 CACHE STRING "Bytes of stack any public entry point may need")
  find_package(Python3 REQUIRED COMPONENTS Interpreter)
  add_test(NAME stack_bound COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/scripts/stack_bound.py
    ${PROJECT_BINARY_DIR} --budget ${PLANECAL_STACK_BUDGET})

  # The default configuration's footprint image, afresh (this preset's has
  # calibration from motion compiled in), held to the 48 KiB flash goal of
  # docs/performance.md; and the same built with link-time optimisation
  # (-flto): it links, within the flash budget and the stack budget (from
  # its main: the link inlines Session::Solve into it), and its demo
  # firmware runs. On the M4F only: fresh configures and builds of their own
  # (about a minute each on two cores).
  if(PLANECAL_BENCH_CORE STREQUAL "m4f")
    set(PLANECAL_FLASH_BUDGET 49152 CACHE STRING "Flash (B) the default float image may take")
    add_test(NAME flash_budget COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/harness/flash_budget.sh ${PROJECT_SOURCE_DIR}
      ${PROJECT_BINARY_DIR}/flash_default ${CMAKE_TOOLCHAIN_FILE} ${PLANECAL_FLASH_BUDGET})
    set_tests_properties(flash_budget PROPERTIES TIMEOUT 600 COST 5000)
    set(PLANECAL_LTO_FLASH_BUDGET 49152 CACHE STRING "Flash (B) the default float image may take when linked with -flto")
    add_test(NAME lto_build COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/harness/lto_build.sh ${PROJECT_SOURCE_DIR}
      ${PROJECT_BINARY_DIR}/lto ${CMAKE_TOOLCHAIN_FILE} ${PLANECAL_QEMU_RUNNER} ${PLANECAL_QEMU_MACHINE}
      ${PLANECAL_TARGET_CPU} ${PLANECAL_LTO_FLASH_BUDGET} ${PLANECAL_STACK_BUDGET})
    set_tests_properties(lto_build PROPERTIES TIMEOUT 600 COST 5000)
  endif()

  # The harness proves each failure mode turns a target test red.
  planecal_target_image(harness_fail harness/fail_image.cc support/target_main.cc)
  add_test(NAME harness_failed_assertion_is_red
    COMMAND ${expect} 1 "^0 passed, 1 failed$" ${run} 30 $<TARGET_FILE:harness_fail>)
  planecal_target_image(harness_fault harness/fault_image.cc)
  add_test(NAME harness_fault_is_red
    COMMAND ${expect} 3 "FAULT: UsageFault" ${run} 30 $<TARGET_FILE:harness_fault>)
  planecal_target_image(harness_hang harness/hang_image.cc)
  add_test(NAME harness_hang_is_red
    COMMAND ${expect} 124 "TIMEOUT" ${run} 3 $<TARGET_FILE:harness_hang>)

  # No heap: the guarded image links (or the build fails), holds no
  # allocator symbol, and runs; the check itself catches a heap user.
  add_test(NAME no_heap_symbols COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/harness/check_no_heap.sh
    ${CMAKE_NM} $<TARGET_FILE:heap_guard>)
  add_test(NAME no_heap_image_runs COMMAND ${run} 30 $<TARGET_FILE:heap_guard>)
  add_executable(heap_canary harness/heap_canary.cc)
  target_link_libraries(heap_canary PRIVATE planecal_port_cortex_m)
  target_link_options(heap_canary PRIVATE --specs=nano.specs --specs=nosys.specs)
  set_target_properties(heap_canary PROPERTIES SUFFIX .elf)
  add_test(NAME harness_heap_check_catches_malloc COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/harness/check_no_heap.sh
    ${CMAKE_NM} $<TARGET_FILE:heap_canary>)
  set_tests_properties(harness_heap_check_catches_malloc PROPERTIES WILL_FAIL TRUE)
endif()

# The consumer test (tests/consumer): this build installed into a prefix, a
# separate project built against the package (and, on the host, against the
# vendored source) and run; under QEMU for the Cortex-M builds. Not in the
# sanitizer build: the consumer would need the same instrumentation flags.
if(NOT CMAKE_CXX_FLAGS MATCHES "sanitize")
  set(consumer ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.sh)
  if(PLANECAL_TARGET_BUILD)
    add_test(NAME consumer_package COMMAND ${consumer} package ${PROJECT_BINARY_DIR} ${PROJECT_BINARY_DIR}/consumer
      ${CMAKE_TOOLCHAIN_FILE} ${PLANECAL_QEMU_RUNNER} ${PLANECAL_QEMU_MACHINE} ${PLANECAL_TARGET_CPU})
  else()
    add_test(NAME consumer_package COMMAND ${consumer} package ${PROJECT_BINARY_DIR} ${PROJECT_BINARY_DIR}/consumer)
    # The vendored build configured and the consumer compiled against its
    # targets; `run.sh vendored` builds the library too and runs it (230 CPU
    # seconds, a tenth of CI's: not here).
    add_test(NAME consumer_vendored
      COMMAND ${consumer} vendored-compile ${PROJECT_BINARY_DIR} ${PROJECT_BINARY_DIR}/consumer_vendored)
  endif()
  # A high cost makes ctest start it first, beside the others, on a clean
  # build that has no timing data yet.
  set_tests_properties(consumer_package PROPERTIES TIMEOUT 600 COST 10000)
endif()

set(PLANECAL_ALL_INCLUDE_FLAGS)
foreach(dir core fitting engine session storage)
  list(APPEND PLANECAL_ALL_INCLUDE_FLAGS -I${PROJECT_SOURCE_DIR}/lib/${dir}/include)
endforeach()
# Compile-time checks: they run the compiler alone, without the build's
# flags, so a second build with the same compiler repeats them exactly; the
# host-release and cortex-m7 presets turn them off (host and cortex-m4f run
# them).
option(PLANECAL_COMPILE_CHECKS "Test that impossible settings and API misuse do not compile" ON)
if(PLANECAL_COMPILE_CHECKS)
  # An impossible configuration does not compile: each case must stop at the
  # static_assert that names it (and the defaults must compile).
  set(config_cases
    "captures_below_six|-DPLANECAL_MAX_CAPTURES=3|PLANECAL_MAX_CAPTURES must be in"
    "captures_above_65535|-DPLANECAL_MAX_CAPTURES=70000|PLANECAL_MAX_CAPTURES must be in"
    "no_stations|-DPLANECAL_MAX_STATIONS=0|PLANECAL_MAX_STATIONS must be in"
    "stations_beyond_captures|-DPLANECAL_MAX_CAPTURES=8 -DPLANECAL_MAX_STATIONS=9|cannot exceed PLANECAL_MAX_CAPTURES"
    "eight_dh_joints|-DPLANECAL_MAX_DH_JOINTS=8|PLANECAL_MAX_DH_JOINTS must be in"
    "tiny_profiles|-DPLANECAL_MAX_PROFILE_POINTS=4|PLANECAL_MAX_PROFILE_POINTS must be in"
    "tiny_subsample|-DPLANECAL_ROBUST_SUBSAMPLE=8|PLANECAL_ROBUST_SUBSAMPLE must be in"
    "one_pose_in_history|-DPLANECAL_POSE_HISTORY=1|PLANECAL_POSE_HISTORY must be in"
    "sweeps_beyond_captures|-DPLANECAL_MAX_CAPTURES=8 -DPLANECAL_MAX_STATIONS=4 -DPLANECAL_MAX_SWEEPS=9|PLANECAL_MAX_SWEEPS must be in")
  foreach(c IN LISTS config_cases)
    string(REPLACE "|" ";" parts "${c}")
    list(GET parts 0 name)
    list(GET parts 1 defines)
    list(GET parts 2 message)
    separate_arguments(defines)
    add_test(NAME config_rejects_${name} COMMAND ${CMAKE_CXX_COMPILER} -std=c++17 -fsyntax-only
      ${PLANECAL_ALL_INCLUDE_FLAGS} -isystem ${EIGEN3_INCLUDE_DIR} -DPLANECAL_CONFIG_ONLY ${defines}
      ${CMAKE_CURRENT_SOURCE_DIR}/support/config_check.cc)
    set_tests_properties(config_rejects_${name} PROPERTIES PASS_REGULAR_EXPRESSION "${message}")
  endforeach()
  add_test(NAME config_defaults_compile COMMAND ${CMAKE_CXX_COMPILER} -std=c++17 -fsyntax-only
    ${PLANECAL_ALL_INCLUDE_FLAGS} -isystem ${EIGEN3_INCLUDE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/support/config_check.cc)

  # API misuse does not compile (tests/support/misuse_check.cc), with the math's
  # include path only (so the HAL case shows the math cannot reach the HAL).
  set(math_include_flags)
  foreach(dir core fitting engine)
    list(APPEND math_include_flags -I${PROJECT_SOURCE_DIR}/lib/${dir}/include)
  endforeach()
  set(misuse_cases
    "dropped_status|MISUSE_DROPPED_STATUS|ignoring returned value of type.*planecal::Status"
    "dropped_result|MISUSE_DROPPED_RESULT|ignoring returned value of type.*planecal::Result"
    "span_to_base|MISUSE_SPAN_TO_BASE|could not convert|conversion from"
    "span_drops_const|MISUSE_SPAN_DROPS_CONST|could not convert|conversion from"
    "math_includes_hal|MISUSE_MATH_INCLUDES_HAL|planecal/hal.h: No such file")
  foreach(c IN LISTS misuse_cases)
    string(REPLACE "|" ";" parts "${c}")
    list(GET parts 0 name)
    list(GET parts 1 define)
    list(SUBLIST parts 2 -1 messages)
    string(JOIN "|" message ${messages})
    add_test(NAME api_rejects_${name} COMMAND ${CMAKE_CXX_COMPILER} -std=c++17 -fsyntax-only -Werror=unused-result
      ${math_include_flags} -isystem ${EIGEN3_INCLUDE_DIR} -D${define} ${CMAKE_CURRENT_SOURCE_DIR}/support/misuse_check.cc)
    set_tests_properties(api_rejects_${name} PROPERTIES PASS_REGULAR_EXPRESSION "${message}")
  endforeach()
  add_test(NAME api_allowed_uses_compile COMMAND ${CMAKE_CXX_COMPILER} -std=c++17 -fsyntax-only -Wall -Werror
    ${math_include_flags} -isystem ${EIGEN3_INCLUDE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/support/misuse_check.cc)
endif()

option(PLANECAL_BUILD_BENCH "Build the Google Benchmark programs" OFF)
if(PLANECAL_BUILD_BENCH AND NOT PLANECAL_TARGET_BUILD)
  add_subdirectory(bench)
endif()

if(NOT PLANECAL_TARGET_BUILD)
  find_package(nlohmann_json 3 REQUIRED)
  add_test(NAME demo_host COMMAND planecal_demo)

  # The C interface, compiled as C.
  enable_language(C)
  add_executable(c_api_test c/c_api_test.c)
  set_target_properties(c_api_test PROPERTIES C_STANDARD 11 C_STANDARD_REQUIRED ON LINKER_LANGUAGE CXX)
  target_compile_options(c_api_test PRIVATE -Wall -Wextra -Werror)
  target_link_libraries(c_api_test PRIVATE planecal planecal_port_host m)
  add_test(NAME c_api_test COMMAND c_api_test)
  add_executable(tool_test host/tool_test.cc)
  target_compile_definitions(tool_test PRIVATE PLANECAL_TOOL="$<TARGET_FILE:planecal_tool>")
  target_link_libraries(tool_test PRIVATE planecal planecal_sim planecal_port_host nlohmann_json::nlohmann_json GTest::gtest_main planecal_test_warnings)
  add_dependencies(tool_test planecal_tool)
  gtest_discover_tests(tool_test DISCOVERY_TIMEOUT 60)
  add_executable(import_test host/import_test.cc)
  target_link_libraries(import_test PRIVATE planecal_tool_core planecal planecal_port_host GTest::gtest_main
    planecal_test_warnings)
  gtest_discover_tests(import_test DISCOVERY_TIMEOUT 60)
  add_test(NAME integrator_guide_example
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/harness/example_check.sh $<TARGET_FILE:planecal_tool> ${PROJECT_SOURCE_DIR})

  # The recorded results are host-release's digits (a Debug build's
  # differ in the last places: other inlining, other rounding).
  if(CMAKE_BUILD_TYPE STREQUAL "Release")
    add_test(NAME still_results_unchanged
      COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/harness/still_results_check.sh $<TARGET_FILE:planecal_tool>
              ${CMAKE_CURRENT_SOURCE_DIR}/data/still_results)
  endif()

  add_executable(api_contract_test host/api_contract_test.cc)
  target_link_libraries(api_contract_test PRIVATE planecal planecal_port_host GTest::gtest_main planecal_test_warnings)
  gtest_discover_tests(api_contract_test DISCOVERY_TIMEOUT 60)

  add_executable(engine_batch_test host/engine_batch_test.cc)
  target_link_libraries(engine_batch_test PRIVATE planecal planecal_sim planecal_port_host GTest::gtest_main
    planecal_test_warnings)
  gtest_discover_tests(engine_batch_test DISCOVERY_TIMEOUT 60)

  # The Monte Carlo executables hold statistical tests only, which need an
  # optimised build (they skip themselves in Debug); the sanitizer preset
  # leaves them out (PLANECAL_STATISTICAL_TESTS OFF) rather than compile them.
  option(PLANECAL_STATISTICAL_TESTS "Build the Monte Carlo test executables" ON)
  if(PLANECAL_STATISTICAL_TESTS)
    add_executable(engine_crlb_test host/engine_crlb_test.cc)
    target_link_libraries(engine_crlb_test PRIVATE planecal planecal_sim planecal_port_host GTest::gtest_main
      planecal_test_warnings)
    gtest_discover_tests(engine_crlb_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
    add_executable(engine_monte_carlo_test host/engine_monte_carlo_test.cc)
    target_link_libraries(engine_monte_carlo_test PRIVATE planecal planecal_sim planecal_port_host GTest::gtest_main
      planecal_test_warnings)
    gtest_discover_tests(engine_monte_carlo_test DISCOVERY_TIMEOUT 60)
  endif()

  add_executable(sweep_test host/sweep_test.cc)
  target_link_libraries(sweep_test PRIVATE planecal planecal_sim planecal_port_host GTest::gtest_main
    planecal_test_warnings)
  gtest_discover_tests(sweep_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)

  # After every gtest_discover_tests above: the long tests' costs, so that a
  # clean build's ctest starts them first (tests/support/test_costs.cmake).
  set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${CMAKE_CURRENT_SOURCE_DIR}/support/test_costs.cmake)
endif()
