// libFuzzer target: the host tool's whole `calibrate --json` path on any
// bytes: the session reader, the run behind it, the solve and the JSON
// writer. Any input must give exit 0, 2 or 3 and exactly one JSON object
// that parses back (the writer must not throw on hostile bytes quoted in a
// message); a refusal to parse names its line, and an ok result is finite.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <nlohmann/json.hpp>
#include <sstream>
#include <memory>
#include <string>

#include "commands.h"
#include "fuzz_support.h"
#include "session_file.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace planecal;
  const std::string text(reinterpret_cast<const char*>(data), size);
  std::ostringstream out;
  tool::CalibrateOptions options;
  options.as_json = true;
  options.log = false;
  const std::unique_ptr<tool::ByteSource> in = tool::MemoryBytes(text);
  static tool::SessionRun run;  // reused: a fresh session on the same storage each input
  const int code = tool::CalibrateSource(*in, options, out, &run);
  if (code != tool::kExitOk && code != tool::kExitBadInput && code != tool::kExitUndetermined) std::abort();
  const nlohmann::json j = nlohmann::json::parse(out.str(), nullptr, false);
  if (j.is_discarded() || !j.is_object() || !j.contains("status")) std::abort();
  if ((code == tool::kExitOk) != (j.at("status") == "ok")) std::abort();
  if (code == tool::kExitOk && out.str().find("null") != std::string::npos) std::abort();
  // Every refusal of the bytes names its line.
  if (code == tool::kExitBadInput && j.at("message").get<std::string>().rfind("line ", 0) != 0) std::abort();
  return 0;
}
