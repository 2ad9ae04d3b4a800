// Seeded, deterministic random numbers for the simulation (no heap, no
// global state, identical on host and target).
#pragma once

#include <cstdint>

namespace planecal::sim {

class Rng {
 public:
  explicit Rng(std::uint64_t seed) : state_(seed) {}

  // splitmix64: 64 uniformly distributed bits.
  std::uint64_t NextBits();
  // Uniform in [0, 1).
  double Uniform();
  // Uniform in [lo, hi).
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  // Standard normal (Box-Muller, one value per call).
  double Gaussian();

 private:
  std::uint64_t state_;
};

}  // namespace planecal::sim
