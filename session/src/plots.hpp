#pragma once
// The report's plots and tables (session/src/plots.cpp). Throw IoError naming the path.
#include <sstream>
#include <string>
#include <vector>

#include "skyshade/runtime/session.hpp"
#include "skyshade/session/loop.hpp"

namespace skyshade::session {

// Per bracket: S_i + sun and recombination time, the states as ticks (timing.svg).
void write_timing_svg(const std::string& path, const std::vector<runtime::SessionFrame>& frames);
// Per HMD frame: the work stacked by stage, the budget, the frames without a pose (hmd_timing.svg).
void write_hmd_timing_svg(const std::string& path, const std::vector<HmdFrameRecord>& frames, double budget_ms);
// Per HMD frame: the pose's corner reprojection RMS (hmd_pose.svg).
void write_pose_svg(const std::string& path, const std::vector<HmdFrameRecord>& frames);
// Per stage over the composited frames.
HmdStats hmd_stats(const std::vector<HmdFrameRecord>& hmd_frames);
LatencyStats latency_stats(const std::vector<HmdFrameRecord>& hmd_frames);
// The brackets' notes, runs of one state and note as one line, at most 200 lines.
void write_bracket_notes(std::ostringstream& md, const std::vector<runtime::SessionFrame>& frames);

}  // namespace skyshade::session
