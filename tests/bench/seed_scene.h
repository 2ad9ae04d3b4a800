// The benchmarks' seed protocol: 7 plates x 10 poses (the base, five
// translations, four rotations) = 70 captures, from hal_sim's 11-pose
// protocol with the last rotation of each plate left out.
#pragma once

#include "planecal_sim/scene.h"

namespace planecal::bench {

inline Status MakeSeventyCaptureScene(sim::Rng& rng, sim::Scene* scene) {
  const Status st = sim::MakeSeedProtocolScene(rng, 7, scene);
  if (st != Status::kOk) return st;
  std::size_t out = 0;
  for (std::size_t j = 0; j < scene->capture_count; ++j) {
    if (j % 11 != 10) scene->captures[out++] = scene->captures[j];
  }
  scene->capture_count = out;
  return Status::kOk;
}

}  // namespace planecal::bench
