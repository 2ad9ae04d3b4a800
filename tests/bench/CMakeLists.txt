# Benchmarks (Google Benchmark), host release builds only: ./scripts/bench.
find_package(benchmark REQUIRED)
find_package(OpenCV QUIET COMPONENTS core imgproc)

add_executable(planecal_bench line_fit_bench.cc engine_bench.cc)
target_link_libraries(planecal_bench PRIVATE planecal planecal_sim benchmark::benchmark planecal_test_warnings)
if(OpenCV_FOUND)
  target_compile_definitions(planecal_bench PRIVATE PLANECAL_BENCH_OPENCV=1)
  target_include_directories(planecal_bench SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(planecal_bench PRIVATE ${OpenCV_LIBS})
  message(STATUS "benchmarks: OpenCV ${OpenCV_VERSION} peers enabled")
else()
  message(STATUS "benchmarks: OpenCV not found, cv::fitLine peers left out")
endif()
