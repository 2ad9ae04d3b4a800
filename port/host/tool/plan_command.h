// `planecal plan --cell CELL.json`: a pose set for a cell, chosen on the
// covariance the solve will report (docs/planning.md).
#pragma once

#include <cstddef>
#include <cstdint>
#include <ostream>
#include <string>

namespace planecal::tool {

struct PlanOptions {
  std::string cell_path;
  std::string out_path;
  std::string svg_path;      // empty: none
  std::size_t poses = 0;     // 0: 30, or up to 120 until the targets are met
  double target_std_deg = 0.0;  // 0: none
  double target_std_mm = 0.0;
  unsigned seed = 1;         // the candidate subsets' random order
  // plan --next: a recorded session whose captures come first; `poses`
  // (default 3) new ones are proposed to add to it.
  std::string next_session;
};

// Writes PLAN.json (and the SVG); prints the same JSON object on out.
// Returns 0, 2 for a cell it cannot read (the message names the field), 3
// when no pose set of the candidates reaches the targets.
int Plan(const PlanOptions& options, std::ostream& out);

// `planecal simulate --plan PLAN.json`: a session recording the plan's
// poses in its cell (PLAN.json's "cell"), `profiles` profiles a pose that
// share the cell's sensor.points, with the cell's nominal hand eye as the
// truth and its sensor and pose noise.
// Returns 0, 2 for a plan it cannot read (the message names the field).
int SimulatePlan(const std::string& plan_path, std::uint64_t seed, std::size_t profiles, const std::string& out_path);

}  // namespace planecal::tool
