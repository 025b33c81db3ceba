// The session commands' shared half: their options -> SessionLoopOptions, the loop, the summary.
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "cli_io.hpp"
#include "session_loop.hpp"
#include "skyshade/calib/site_file.hpp"

namespace skyshade::cli {
namespace {

using nlohmann::ordered_json;

// The sky camera's model path: --sky-model, else the site file's.
std::string sky_model_path(const Args& args) {
  if (auto m = args.value("sky-model")) return *m;
  if (auto site = args.value("site")) {
    std::string path = calib::load_site_file(*site).sky_camera_model;
    if (path.empty()) throw InvalidArgument(*site + ": the site file names no sky camera model");
    return path;
  }
  throw UsageError("give the sky camera's model: --sky-model FILE or --site SITE.json");
}

// The summary on stdout: JSON with --json, else a few lines.
void print_summary(const Args& args, const session::SessionResult& r, const std::string& out) {
  const runtime::SessionSummary& s = r.sky;
  const session::SourceSummary& rr = r.source;
  const session::HmdStats& h = r.hmd;
  if (args.flag("json")) {
    ordered_json j;
    j["brackets"] = s.brackets;
    j["measured"] = s.measured;
    j["unchanged"] = s.unchanged;
    j["held"] = s.held;
    j["stale"] = s.stale;
    j["none"] = s.none;
    j["refused"] = s.refused;
    j["time_went_backwards"] = s.time_went_backwards;
    j["frames_damaged"] = rr.damaged;
    j["frames_dropped"] = rr.dropped;
    j["worst_S_rms"] = r.compared ? ordered_json(r.worst_S_rms) : ordered_json(nullptr);
    j["timings_ms"] = {{"sky_total", s.ms_sky_total}, {"recombine_total", s.ms_recombine_total}, {"wall", r.wall_s * 1e3}};
    j["written"] = r.written;
    if (r.hmd_half) {
      auto js = [](const session::StageStats& v) { return ordered_json{{"mean", v.mean}, {"p95", v.p95}, {"max", v.max}}; };
      j["hmd"] = {{"frames", r.frames.size()}, {"composited", h.composited}, {"pose_lost", r.pose_lost},
                  {"no_sky", r.no_sky}, {"refused", r.refused}, {"planes_skipped", r.planes_skipped},
                  {"planes_total", r.planes_total}, {"reshaded", r.reshaded}, {"sky_stale", r.sky_stale},
                  {"ms", {{"sky", js(h.sky)}, {"recombine", js(h.recombine)}, {"shade", js(h.shade)},
                          {"composite", js(h.composite)}, {"work", js(h.work)}, {"locate", js(h.locate)}, {"sky_wait", js(h.sky_wait)},
                          {"latency", r.live ? js(h.latency) : ordered_json(nullptr)}}},
                  {"latency_shown", !r.live ? ordered_json(nullptr)
                                            : ordered_json{{"frames", h.latency_shown.frames}, {"mean", h.latency_shown.mean},
                                                           {"p50", h.latency_shown.p50}, {"p95", h.latency_shown.p95},
                                                           {"p99", h.latency_shown.p99}, {"max", h.latency_shown.max},
                                                           {"over_33_ms", h.latency_shown.over_33_ms},
                                                           {"over_50_ms", h.latency_shown.over_50_ms}}},
                  {"worst_pose_error", !r.has_pose_truth ? ordered_json(nullptr)
                                                          : ordered_json{{"position_m", r.worst_pose_m}, {"rotation_deg", r.worst_pose_deg}}},
                  {"renderer", r.renderer}};
    }
    std::cout << json_text(j) << "\n";
  } else {
    std::printf("brackets          %llu: %llu measured, %llu unchanged (skipped), %llu held, %llu stale, %llu none\n",
                static_cast<unsigned long long>(s.brackets), static_cast<unsigned long long>(s.measured),
                static_cast<unsigned long long>(s.unchanged), static_cast<unsigned long long>(s.held),
                static_cast<unsigned long long>(s.stale), static_cast<unsigned long long>(s.none));
    if (r.compared) std::printf("vs truth          worst S RMS %.3f %% over %zu brackets\n", 100 * r.worst_S_rms, r.compared);
    if (r.hmd_half)
      std::printf("HMD frames        %zu: %llu composited, %llu pose lost, %llu before the first sky; work mean %.1f ms, p95 %.1f ms\n",
                  r.frames.size(), static_cast<unsigned long long>(h.composited), static_cast<unsigned long long>(r.pose_lost),
                  static_cast<unsigned long long>(r.no_sky), h.work.mean, h.work.p95);
    std::printf("wrote             %s (report.md, frames.jsonl, timing.svg, sky.svg, %zu planes%s)\n", out.c_str(),
                r.written.size(), r.hmd_half ? ", hmd.jsonl, frames/" : "");
  }
}

}  // namespace

std::set<std::string> session_value_options(std::initializer_list<const char*> extra) {
  std::set<std::string> o{"sky-model", "site", "R-enu-cam", "radiometry", "basis", "out", "stride", "threads", "unchanged",
                          "max-sky-age-s", "scene", "hmd-model", "albedo", "budget-ms", "supersample", "poses",
                          "sky-thread", "sky-nice", "pose", "first-sky-wait-s"};
  for (const char* e : extra) o.insert(e);
  return o;
}
std::set<std::string> session_flags(std::initializer_list<const char*> extra) {
  std::set<std::string> o{"json", "quiet", "no-skip", "no-frames", "deterministic", "latest-sky", "pin-threads"};
  for (const char* e : extra) o.insert(e);
  return o;
}

session::SessionLoopOptions session_loop_options(const Args& args, const std::string& dir, bool hmd_half,
                                                 bool deterministic_default) {
  session::SessionLoopOptions o;
  o.out_dir = args.required("out");
  // The values first, so that a bad one is said before any file is read.
  // --stride N, or auto (the default): the largest of 1, 2, 4 that keeps samples <= 0.6 deg apart.
  o.stride_px = args.value("stride").value_or("auto") == "auto"
                    ? -1
                    : static_cast<int>(parse_integer(*args.value("stride"), "--stride (auto or)", 1, 64));
  o.threads = args.threads_or("threads", 1);
  o.sky_unchanged_relative = args.number_or("unchanged", o.sky_unchanged_relative, Range::between(0, 1));
  o.max_sky_age_s = args.number_or("max-sky-age-s", o.max_sky_age_s, Range::non_negative());
  o.no_skip = args.flag("no-skip");
  o.budget_ms = args.number_or("budget-ms", o.budget_ms, Range::positive());
  o.albedo = args.number_or("albedo", o.albedo, Range::between(0, 1));
  o.supersample = args.number_or("supersample", o.supersample, Range::between(0.25, 8));
  o.write_frames = !args.flag("no-frames");
  o.progress = !args.flag("quiet");
  // The sky half's thread (docs/SESSION.md "Threads"): on unless --sky-thread off (today's loop).
  const std::string sky_thread = args.value("sky-thread").value_or("on");
  if (sky_thread != "on" && sky_thread != "off") throw UsageError("--sky-thread: expected on or off, got '" + sky_thread + "'");
  o.sky_thread = sky_thread == "on";
  if (args.flag("deterministic") && args.flag("latest-sky")) throw UsageError("give one of --deterministic and --latest-sky");
  o.deterministic = args.flag("deterministic") || (deterministic_default && !args.flag("latest-sky"));
  o.sky_nice = args.int_or("sky-nice", o.sky_nice, 0, 19);
  o.pin_threads = args.flag("pin-threads");
  // Latest sky: frames pass through until the first sky is published; a bounded wait for it on request.
  o.first_sky_wait_s = args.number_or("first-sky-wait-s", o.first_sky_wait_s, Range::between(0, 3600));
  // The HMD pose: tracked frame to frame (default) or searched over the whole frame every time.
  const std::string pose = args.value("pose").value_or("tracked");
  if (pose != "tracked" && pose != "full-frame") throw UsageError("--pose: expected tracked or full-frame, got '" + pose + "'");
  o.pose_tracking = pose == "tracked";
  if (const auto r = args.value("R-enu-cam")) o.R_enu_cam = parse_rotation(*r);
  o.sky_model = sky_model_path(args);
  if (!args.value("radiometry") && dir.empty()) throw UsageError("give the sky camera's radiometric model: --radiometry FILE");
  o.radiometry = args.value("radiometry").value_or(dir + "/radiometry.json");
  o.basis = args.required("basis");
  o.truth = args.value("truth").value_or(dir.empty() ? std::string() : dir + "/truth.jsonl");
  if (hmd_half) {
    if (!args.value("site")) throw UsageError("--scene needs --site SITE.json (the surveyed tags)");
    o.scene = args.required("scene");
    o.site = *args.value("site");
    o.hmd_model = args.value("hmd-model").value_or("");
    o.hmd_truth = dir.empty() ? std::string() : dir + "/hmd_truth.jsonl";
    o.poses = args.value("poses").value_or("");
  }
  return o;
}

int run_session(const Args& args, SessionFeed& feed, const std::string& data_dir) {
  // replay: deterministic unless --latest-sky; live: the latest sky unless --deterministic.
  const session::SessionLoopOptions o = session_loop_options(args, data_dir, feed.hmd_half, feed.command != "live");
  const session::SessionResult r = session::run_session_loop(o, feed);
  print_summary(args, r, o.out_dir);
  if (r.failure.empty()) return 0;
  std::fprintf(stderr, "%s\n", r.failure.c_str());
  return 1;
}

}  // namespace skyshade::cli
