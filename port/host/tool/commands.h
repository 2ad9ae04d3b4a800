// The host tool's session commands (calibrate, verify), writing their one
// JSON object (or text) to a caller's stream, so the tool and the fuzz
// target run exactly the same code.
#pragma once

#include <ostream>
#include <string>
#include <utility>
#include <vector>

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
  bool sweeps = false;  // moving profiles at constant velocity as sweeps, and the time offset
  bool log = true;  // a summary line on stderr
};

// Prints {"status": "error", ...} (as_json) or a line on stderr; returns
// exit_code. Any bytes in message are written as valid UTF-8.
int Fail(std::ostream& out, bool as_json, int exit_code, const std::string& code, const std::string& message);

// A session file that could not be read (exit 2, the message names the
// line), and a session run that stopped early (bad input: 2; otherwise 3).
int FailRead(std::ostream& out, bool as_json, const ReadError& e);
int FailRun(std::ostream& out, bool as_json, const SessionRun& run);

// Runs a session file through the library with each profile's use kept
// (verify, report): kExitOk, or the failure printed as JSON and its exit
// status.
int RunSessionFile(const std::string& session_path, SessionRun* run, std::ostream& out);

// Each station's used points against their own best-fit plane under a
// calibration (verify's numbers): the RMS from the captures' moments, the
// largest distance from a second reading of the session. Empty, with
// *error, when the second reading fails.
struct StationFlatness {
  std::uint32_t id = 0;
  std::size_t points = 0;
  Plane<double> plane;
  double rms = 0.0;
  double max = 0.0;
};
std::vector<StationFlatness> Flatness(const std::string& session_path, const SessionRun& run,
                                     const Transform<double>& he, ReadError* error);

// The contract's reasons for rejected profiles with their counts (they add
// up to the rejected count), in the order the JSON lists them.
std::vector<std::pair<std::string, std::size_t>> RejectedCounts(const SessionCounts& counts);

// The hand-eye transform of a `calibrate --json` result file; false with a
// message when it cannot be read or holds no calibration.
bool ReadCalibration(const std::string& path, Transform<double>* out, std::string* message);

// calibrate: streams the session file (plain, gzip or zstd) or bytes
// through the library and prints the result. Returns the contract's exit status.
int Calibrate(const std::string& path, const CalibrateOptions& options, std::ostream& out);
// scratch, when given, holds the run and is reused from call to call (its
// 0.75 MB of pending slots and the session are not built again).
int CalibrateSource(ByteSource& in, const CalibrateOptions& options, std::ostream& out,
                    SessionRun* scratch = nullptr);

// verify: the flatness of each plate under a calibration.
int Verify(const std::string& calibration_path, const std::string& session_path, std::ostream& out);

}  // namespace planecal::tool
