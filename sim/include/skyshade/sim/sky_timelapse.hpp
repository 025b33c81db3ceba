#pragma once
// The simulated sky time-lapse behind `skyshade sky record` and `skyshade session simulate`:
// raw RGGB brackets of the sky simulator pushed into a capture recording, the sun following SPA
// over the site, with the exact truth of every bracket.
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/sim/sky_simulator.hpp"

namespace skyshade::sim {

struct SkyTimelapse {
  SimulatedCamera camera;     // model, pose, radiometry, noise
  std::string camera_model_path{};       // stored in the recording's settings
  calib::SunOptions site{};
  calib::CivilTime start{};
  double interval_s = 60;               // between brackets, on the recording's clock
  // The sun's clock runs this many times the recording's: a long session's shadows cross several
  // texels in a few minutes of replay (the sun at bracket k is at start + k * interval_s * scale).
  double sun_time_scale = 1;
  int brackets = 4;
  int repeat_every = 0;                  // every N-th bracket repeats the previous sky (0: never)
  std::vector<int> cie_types{12};        // spread over the brackets in order
  std::vector<double> exposures_s{};
  double zenith_luminance_cd_m2 = 5000;
  double sun_illuminance_lux = 80000;
  std::string dome_spec = "geodesic:8";  // of the truth's S
};

struct TimelapseBracket {
  SkyScene scene;   // the sky the bracket was rendered from
  std::int64_t wall_ns = 0;    // its first frame
  std::int64_t duration_ns = 0;
};

// Adds camera "sim:sky" (settings role=sky) to the recorder and pushes every bracket; appends
// one truth line per bracket (bracket_id, wall_ns, cie_type, dome, S, sun) to *truth_jsonl.
// progress (optional): brackets recorded so far, and of how many.
std::vector<TimelapseBracket> record_sky_timelapse(capture::Recorder& recorder, const SkyTimelapse& timelapse,
                                                   std::string* truth_jsonl,
                                                   const std::function<void(int, int)>& progress = {});
}  // namespace skyshade::sim
