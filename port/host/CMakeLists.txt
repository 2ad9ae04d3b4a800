# Host port: the assert backend for programs that run on the build machine.
add_library(planecal_port_host STATIC assert_host.cc)
add_library(planecal::port_host ALIAS planecal_port_host)
set_target_properties(planecal_port_host PROPERTIES EXPORT_NAME port_host)
target_link_libraries(planecal_port_host PUBLIC planecal PRIVATE $<BUILD_INTERFACE:planecal_strict_warnings>)
install(TARGETS planecal_port_host EXPORT planecal-targets)

# The host tool of docs/session-format.md.
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
# The session-file reader is a library of its own so that the fuzz target
# links exactly what the tool runs.
find_package(yaml-cpp REQUIRED)
find_package(ZLIB REQUIRED)
find_package(zstd REQUIRED)
# The tool in two libraries: reading, importing and calibrating (what the
# fuzz targets link, so their build compiles no more), and the commands on
# top of a calibration (report, spheres, plan).
add_library(planecal_tool_io STATIC tool/byte_stream.cc tool/session_file.cc tool/commands.cc tool/pose_formats.cc tool/import.cc)
target_include_directories(planecal_tool_io PUBLIC tool)
target_link_libraries(planecal_tool_io PUBLIC planecal planecal_port_host PRIVATE nlohmann_json::nlohmann_json yaml-cpp ZLIB::ZLIB zstd::libzstd_shared
  planecal_test_warnings)
add_library(planecal_tool_core STATIC tool/report.cc tool/spheres.cc tool/plan_command.cc)
target_link_libraries(planecal_tool_core PUBLIC planecal_tool_io PRIVATE planecal_sim nlohmann_json::nlohmann_json
  planecal_test_warnings)
add_executable(planecal_tool tool/planecal_main.cc)
set_target_properties(planecal_tool PROPERTIES OUTPUT_NAME planecal RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
install(TARGETS planecal_tool)
target_link_libraries(planecal_tool PRIVATE planecal_tool_core planecal planecal_sim planecal_port_host
  nlohmann_json::nlohmann_json CLI11::CLI11 planecal_test_warnings)
