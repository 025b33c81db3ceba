#pragma once
// The command-line options of the simulated sky time-lapse (sim/ records it) behind
// `skyshade sky record` and `skyshade session simulate`.
#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "args.hpp"
#include "skyshade/sim/sky_simulator.hpp"
#include "skyshade/sim/sky_timelapse.hpp"

namespace skyshade::cli {

using sim::SkyTimelapse;
using sim::TimelapseBracket;

// --noise none|realistic|low-light|FULLWELL_E,READ_E,DARK_E_PER_S (default realistic: 10 000 e-,
// 5 e- read, 20 e-/s dark); --no-noise is --noise none. Throws UsageError naming --noise.
sim::SensorNoise parse_noise(const Args& args);

// From the options sky_timelapse_options() names (--noise among them, and the flag --no-noise).
SkyTimelapse sky_timelapse_from_args(const Args& args);
const std::vector<std::string>& sky_timelapse_options();

// record_sky_timelapse's progress on stderr: "sky record: bracket k/n", one line redrawn.
inline void print_sky_record_progress(int done, int total) {
  std::fprintf(stderr, "\rsky record: bracket %d/%d", done, total);
  if (done == total) std::fprintf(stderr, "\n");
}

}  // namespace skyshade::cli
