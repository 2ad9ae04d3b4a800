// Simulated profiles with known truth, for tests and benchmarks.
#include "planecal_sim/profile_sim.h"

#include <cmath>
#include <limits>

namespace planecal::sim {

template <typename S>
Line<S> TrueLine(const ProfileSpec& spec) {
  const double norm = std::sqrt(1.0 + spec.slope * spec.slope);
  Line<S> line;
  line.normal = Vec2<S>(static_cast<S>(-spec.slope / norm), static_cast<S>(1.0 / norm));
  line.offset = static_cast<S>(-spec.z0 / norm);
  return line;
}

template <typename S>
std::size_t GenerateProfile(const ProfileSpec& spec, Rng& rng, Span<ProfilePoint<S>> out) {
  const std::size_t n = out.size();
  const double step = n > 1 ? (spec.x_max - spec.x_min) / static_cast<double>(n - 1) : 0.0;
  const double edge_x = spec.x_max - spec.background_fraction * (spec.x_max - spec.x_min);
  std::size_t on_plate = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double x_true = spec.x_min + step * static_cast<double>(i);
    double x = x_true + spec.sigma_x * rng.Gaussian();
    double z = spec.z0 + spec.slope * x_true + spec.sigma_z * rng.Gaussian();
    const bool background = x_true > edge_x;
    if (background) z += spec.background_offset;
    const double u = rng.Uniform();
    if (u < spec.dropout_fraction) {
      x = std::numeric_limits<double>::quiet_NaN();
      z = std::numeric_limits<double>::quiet_NaN();
    } else if (u < spec.dropout_fraction + spec.spike_fraction) {
      // One draw per statement: the order of operand evaluation is unspecified,
      // and host and target must produce the same profile from one seed.
      const double sign = rng.Uniform() < 0.5 ? -1.0 : 1.0;
      z += sign * rng.Uniform(0.5, 8.0);
    } else if (!background) {
      ++on_plate;
    }
    out[i].x = static_cast<S>(x);
    out[i].z = static_cast<S>(z);
  }
  return on_plate;
}

template Line<float> TrueLine<float>(const ProfileSpec&);
template Line<double> TrueLine<double>(const ProfileSpec&);
template std::size_t GenerateProfile<float>(const ProfileSpec&, Rng&, Span<ProfilePoint<float>>);
template std::size_t GenerateProfile<double>(const ProfileSpec&, Rng&, Span<ProfilePoint<double>>);

}  // namespace planecal::sim
