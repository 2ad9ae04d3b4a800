// Simulated laser profiles of a straight plate line with the defects a real
// profiler shows: noise, a background segment beyond the plate edge, spikes
// and dropouts. Truth is the line z = z0 + slope * x in the sensor plane.
#pragma once

#include <cstddef>

#include "planecal/line_fit.h"
#include "planecal/span.h"
#include "planecal_sim/random.h"

namespace planecal::sim {

struct ProfileSpec {
  double slope = 0.2;                // dz/dx of the plate line
  double z0 = 150.0;                 // range at x = 0, mm
  double x_min = -25.0;              // field of view, mm
  double x_max = 25.0;
  double sigma_z = 0.01;             // range noise, mm
  double sigma_x = 0.0;              // noise along the line, mm
  double background_fraction = 0.0;  // points beyond the plate edge (at the x_max end)
  double background_offset = 20.0;   // how far behind the plate the background lies, mm
  double spike_fraction = 0.0;       // isolated wild points
  double dropout_fraction = 0.0;     // points without a return (NaN)
};

// The true line in planecal's form: normal . (x, z) + offset = 0, unit
// normal with normal.z > 0.
template <typename S>
Line<S> TrueLine(const ProfileSpec& spec);

// Fills out with one profile (out.size() points, evenly spaced in x) and
// returns how many are on the plate (not background, spike or dropout).
template <typename S>
std::size_t GenerateProfile(const ProfileSpec& spec, Rng& rng, Span<ProfilePoint<S>> out);

}  // namespace planecal::sim
