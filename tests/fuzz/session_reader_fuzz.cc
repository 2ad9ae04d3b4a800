// libFuzzer target: the host tool's session reader alone (StreamSession),
// without the session and the solve behind it, so that each input costs
// the parse and nothing else, and the tool's refusal as JSON (FailRead,
// the writer that must not throw on hostile bytes quoted in a message).
// session_file_fuzz runs the whole `calibrate --json` path at a far lower
// rate. Checked: records come in file order, a pose is a finite rotation
// and translation, a refusal is one JSON object that names its line.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "commands.h"
#include "session_file.h"

namespace {

using namespace planecal;

class CheckingSink : public tool::RecordSink {
 public:
  bool OnRecord(const tool::Record& r, const tool::SessionMeta& /*meta*/, Span<const ProfilePoint<double>> /*points*/,
                Span<const double> joints) override {
    if (r.line <= last_line_) std::abort();  // one record a line, in order
    last_line_ = r.line;
    if (r.kind == tool::Record::Kind::kPose) {
      const Mat3<double>& rot = r.pose.rotation;
      if (!rot.allFinite() || !r.pose.translation.allFinite()) std::abort();
      // The reader refuses quaternions off unit norm by more than 1e-3.
      if ((rot.transpose() * rot - Mat3<double>::Identity()).cwiseAbs().maxCoeff() > 1e-2) std::abort();
    }
    for (const double q : joints) {
      if (!std::isfinite(q)) std::abort();
    }
    return true;
  }

 private:
  std::size_t last_line_ = 0;
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  const std::unique_ptr<tool::ByteSource> in = tool::MemoryBytes(text);
  CheckingSink sink;
  tool::SessionMeta meta;
  tool::ReadError error;
  if (tool::StreamSession(*in, sink, &meta, &error)) return 0;
  std::ostringstream out;
  if (tool::FailRead(out, true, error) != tool::kExitBadInput) std::abort();
  const nlohmann::json j = nlohmann::json::parse(out.str(), nullptr, false);
  if (j.is_discarded() || !j.is_object() || j.value("code", "") != "bad_input") std::abort();
  if (j.at("message").get<std::string>().rfind("line ", 0) != 0) std::abort();
  return 0;
}
