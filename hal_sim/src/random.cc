// splitmix64 and Box-Muller: small, deterministic, portable.
#include "planecal_sim/random.h"

#include <cmath>

namespace planecal::sim {

std::uint64_t Rng::NextBits() {
  state_ += 0x9E3779B97F4A7C15ull;
  std::uint64_t z = state_;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

double Rng::Uniform() { return static_cast<double>(NextBits() >> 11) * (1.0 / 9007199254740992.0); }

double Rng::Gaussian() {
  const double two_pi = 6.283185307179586476925;
  double u1 = Uniform();
  while (u1 <= 0.0) u1 = Uniform();
  const double u2 = Uniform();
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(two_pi * u2);
}

}  // namespace planecal::sim
