// The host tool's session commands (calibrate, verify), writing their one
// JSON object (or text) to a caller's stream, so the tool and the fuzz
// target run exactly the same code.
#pragma once

#include <ostream>
#include <string>

#include "session_file.h"

namespace planecal::tool {

inline constexpr double kRadToDeg = 57.29577951308232;

inline constexpr int kExitOk = 0;
inline constexpr int kExitBadInput = 2;
inline constexpr int kExitUndetermined = 3;

struct CalibrateOptions {
  bool as_json = false;
  double max_std_deg = 0.1;  // weak_geometry tolerances; 0 turns one off
  double max_std_mm = 0.5;
  bool log = true;  // a summary line on stderr
};

// Prints {"status": "error", ...} (as_json) or a line on stderr; returns
// exit_code. Any bytes in message are written as valid UTF-8.
int Fail(std::ostream& out, bool as_json, int exit_code, const std::string& code, const std::string& message);

// calibrate: reads the session file (or takes parsed data) and prints the
// result. Returns the contract's exit status.
int Calibrate(const std::string& path, const CalibrateOptions& options, std::ostream& out);
int CalibrateData(const SessionData& data, const CalibrateOptions& options, std::ostream& out);

// verify: the flatness of each plate under a calibration.
int Verify(const std::string& calibration_path, const std::string& session_path, std::ostream& out);

}  // namespace planecal::tool
