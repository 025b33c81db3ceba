#pragma once
// The session loop shared by `skyshade replay` (a recording) and `skyshade live` (cameras):
// sky frames grouped into brackets -> S_i and the sun -> recombination; HMD frames -> pose ->
// planes in view -> shading -> composite; per-frame records, the report and its plots.
// docs/SESSION.md.
#include <cstddef>
#include <functional>
#include <initializer_list>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "args.hpp"
#include "skyshade/capture/frame.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/runtime/compositor.hpp"

namespace skyshade::cli {

struct FeedFrame {
  bool hmd = false;      // false: a sky frame (bracket_id / bracket_index set)
  capture::Frame frame;
};

// What the sources said, for the report.
struct SourceSummary {
  std::string line;                  // one sentence ("Recording: N frames indexed, ...")
  std::uint64_t damaged = 0;
  std::uint64_t dropped = 0;         // frames the session let go (live: processing fell behind)
  std::vector<std::string> events;   // gaps, reorders, drops, reconnects
};

struct SessionFeed {
  std::string title;                 // the report's heading
  std::string command = "replay";    // the progress lines' prefix on stderr ("live" for cameras)
  std::string data_dir;              // a recording: defaults for radiometry.json, truth files
  bool hmd_half = false;             // HMD frames come (with --scene and --site)
  std::size_t bracket_size = 0;      // exposures per bracket when known (0: by bracket_id only)
  bool live = false;                 // frames' host_monotonic_ns are this machine's: latency is meaningful
  std::function<std::optional<FeedFrame>()> next;  // nullopt: the end
  std::function<SourceSummary()> summary;
};

// The loop; options as `skyshade replay`'s (docs/SESSION.md). Returns the exit code.
int run_session_loop(const Args& args, SessionFeed& feed);

// Recorded frames as the loop's inputs. InvalidArgument for what they cannot be.
std::string cfa_of(capture::PixelFormat format);                 // "RGGB", ..., "none"
luminance::BracketFrame bracket_frame_of(const capture::Frame& frame);  // raw mono / Bayer / RGB
runtime::RgbImage rgb_of(const capture::Frame& frame, int width, int height);  // MJPEG, RGB8, Mono8

// The value options and flags every session command takes, plus `extra`.
std::set<std::string> session_value_options(std::initializer_list<const char*> extra);
std::set<std::string> session_flags(std::initializer_list<const char*> extra = {});

}  // namespace skyshade::cli
