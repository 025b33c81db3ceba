#pragma once
// The session loop (docs/SESSION.md) shared by `skyshade replay` (a recording) and `skyshade
// live` (cameras): sky frames grouped into brackets -> S_i and the sun -> recombination; HMD
// frames -> pose -> planes in view -> shading -> composite; per-frame records (frames.jsonl,
// hmd.jsonl, frames/), the report (report.md) and its plots. A feed supplies the frames; the
// loop writes its files under SessionLoopOptions::out_dir and returns what it found.
#include <cstddef>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/capture/frame.hpp"
#include "skyshade/runtime/session.hpp"

namespace skyshade::session {

struct SessionLoopOptions {
  std::string out_dir;            // required: created if missing
  std::string sky_model;          // required: the sky camera's model file
  Eigen::Matrix3d R_enu_cam = Eigen::Matrix3d::Identity();  // the sky camera's orientation (`skyshade register`)
  std::string radiometry;         // required: the sky camera's radiometric model file
  std::string basis;              // required: the baked basis store
  std::string truth;              // per-bracket truth (truth.jsonl); empty or missing: none
  int stride_px = -1;             // sky table stride; -1: the largest of 1, 2, 4 keeping samples <= 0.6 deg apart
  int threads = 1;                // the bracket measurement's; 0: all cores
  double sky_unchanged_relative = runtime::SessionOptions{}.sky_unchanged_relative;
  double max_sky_age_s = runtime::SessionOptions{}.max_sky_age_s;
  bool no_skip = false;           // the naive loop: every bracket recombined, every plane, every frame re-shaded
  // The HMD half (the feed's hmd_half): the scene, the site's surveyed tags, the HMD lens.
  std::string scene;
  std::string site;               // required with the HMD half
  std::string hmd_model;          // empty: the site file's
  std::string hmd_truth;          // per-frame pose truth (hmd_truth.jsonl); empty or missing: none
  std::string poses;              // an external pose stream instead of the tags; empty: the tags
  double albedo = 0.6;
  double supersample = 1.0;
  double budget_ms = 33;          // per HMD frame, drawn in the plots
  bool write_frames = true;       // the composites as frames/NNNNNN.png
  bool progress = true;           // progress lines on stderr
  bool hash_frames = false;       // HmdFrameRecord::frame_hash (tests: the frames without writing them)
  // The pose from tags tracked frame to frame (windows around the predicted tags, a full-frame
  // search when one is lost: runtime::PoseTracker); false: every frame searched whole (today's).
  bool pose_tracking = true;
  // The sky half on its own thread (docs/SESSION.md "Threads"); off: today's loop, the sky's
  // work on the HMD frame's path.
  bool sky_thread = true;
  // With the sky thread: each HMD frame on the sky of every bracket fed before it, waited for
  // when still in work (the same frames on every run and thread count, and as sky_thread off);
  // false (live): on whatever sky is published, never waited for: the frames before the first
  // sky pass through unaltered (no_sky, "before the first sky").
  bool deterministic = true;
  // Latest sky only: how long the first posed frame after the first bracket may wait for that
  // bracket's sky (its wait recorded in ms_sky_wait); 0 (the default): never. For a replay run
  // faster than the sky table's build (a test) that still wants frames composited.
  double first_sky_wait_s = 0;
  int sky_nice = 10;              // the sky thread's nice above the process's (0..19, capped at 19): below the HMD thread
  // The alternative to the nice (docs/SESSION.md "Priority and pinning"): the HMD thread on the
  // first CPU the process may use, the sky thread and its workers on the second; the caller's
  // affinity is restored when the loop returns. Fewer than 2 CPUs, or a refusal: not pinned.
  bool pin_threads = false;
  void validate() const;          // InvalidArgument naming the field and value
};

struct FeedFrame {
  bool hmd = false;  // false: a sky frame (bracket_id / bracket_index set)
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
  bool hmd_half = false;             // HMD frames come (needs SessionLoopOptions::scene and site)
  std::size_t bracket_size = 0;      // exposures per bracket when known (0: by bracket_id only)
  bool live = false;                 // frames' host_monotonic_ns are this machine's: latency is meaningful
  std::function<std::optional<FeedFrame>()> next;  // nullopt: the end
  std::function<SourceSummary()> summary;
};

// Per HMD frame: the work the frame needed, stacked (ms), and the pose's residual.
struct HmdFrameRecord {
  std::uint64_t sequence = 0;
  std::string state;               // composited, pose_lost, no_sky, refused
  bool composited = false, pose_ok = false;
  double ms_sky = 0, ms_recombine = 0, ms_shade = 0, ms_composite = 0, ms_locate = 0;
  double ms_decode = 0;            // the frame to RGB (MJPEG, YUYV, ...)
  double ms_sky_wait = 0;          // deterministic with the sky thread: waited for the frame's sky
  double pose_rms_px = 0;
  double latency_ms = -1;          // live only
  std::uint64_t frame_hash = 0;    // FNV-1a of the frame shown (composite or pass-through); 0 refused
};

// Per HMD stage over the composited frames (ms).
struct StageStats {
  double mean = 0, p95 = 0, max = 0;
};

// Latency (capture to shown) over every frame shown, composited or passed through (live only):
// what bench_long_session reports. Quantiles interpolated between the sorted values.
struct LatencyStats {
  std::uint64_t frames = 0;
  double mean = 0, p50 = 0, p95 = 0, p99 = 0, max = 0;
  std::uint64_t over_33_ms = 0, over_50_ms = 0;
};

struct HmdStats {
  StageStats sky, recombine, shade, composite, work, locate, latency, sky_wait;  // composited frames
  LatencyStats latency_shown;
  std::uint64_t composited = 0;
};

struct SessionResult {
  runtime::SessionSummary sky;                // the brackets' states and times
  std::vector<runtime::SessionFrame> brackets;
  SourceSummary source;
  std::size_t compared = 0;                   // brackets compared with the truth
  double worst_S_rms = 0;
  std::vector<std::string> written;           // the planes' alpha files
  double wall_s = 0;
  // The HMD half.
  bool hmd_half = false, live = false;
  std::vector<HmdFrameRecord> frames;
  HmdStats hmd;
  std::uint64_t pose_lost = 0, no_sky = 0, refused = 0, planes_skipped = 0, planes_total = 0, reshaded = 0, sky_stale = 0;
  bool has_pose_truth = false;
  double worst_pose_m = 0, worst_pose_deg = 0;
  std::string renderer;                       // the compositor's GL renderer
  // Non-empty when no bracket gave a sky: the session failed (its report says why).
  std::string failure;
};

// Runs the feed to its end. Throws InvalidArgument (options, no bracketed sky frames at all),
// IoError / ParseError (the files); bad frames are held or refused, said in the records.
SessionResult run_session_loop(const SessionLoopOptions& options, SessionFeed& feed);

// FNV-1a over bytes (the frames' hashes).
std::uint64_t fnv1a(const std::uint8_t* data, std::size_t size);

}  // namespace skyshade::session
