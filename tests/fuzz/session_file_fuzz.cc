// libFuzzer target: the host tool's session reader and the run behind it.
// Any text must parse or be refused with a line; a parsed session must run
// and, when it calibrates, give finite numbers.
#include <cstddef>
#include <cstdint>
#include <string>

#include "fuzz_support.h"
#include "session_file.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace planecal;
  const std::string text(reinterpret_cast<const char*>(data), size);
  tool::SessionData session;
  tool::ReadError error;
  if (!tool::ParseSession(text, &session, &error)) {
    if (error.line == 0 || error.message.empty()) std::abort();  // every refusal names its line
    return 0;
  }
  tool::SessionRun run;
  tool::RunSession(session, &run);
  if (run.status != Status::kOk) return 0;
  Calibration<double> cal;
  if (run.session->Solve(&cal) == Status::kOk) fuzz::RequireFinite(cal);
  return 0;
}
