# libFuzzer targets (clang only): the tool's calibrate path, its session
# reader alone, the session's profile ingest, the record decoder and the
# importer. Everything in this build carries
# -fsanitize=fuzzer-no-link,address,undefined (CMakePresets.json, "fuzz").
foreach(target session_file session_reader profile_ingest record import)
  add_executable(${target}_fuzz ${target}_fuzz.cc)
  target_link_options(${target}_fuzz PRIVATE -fsanitize=fuzzer)
  target_link_libraries(${target}_fuzz PRIVATE planecal planecal_port_host planecal_test_warnings)
endforeach()
target_link_libraries(record_fuzz PRIVATE planecal_sim_scripted)
find_package(nlohmann_json 3 REQUIRED)
target_link_libraries(session_file_fuzz PRIVATE planecal_tool_io nlohmann_json::nlohmann_json)
target_link_libraries(session_reader_fuzz PRIVATE planecal_tool_io nlohmann_json::nlohmann_json)
target_link_libraries(import_fuzz PRIVATE planecal_tool_io)
