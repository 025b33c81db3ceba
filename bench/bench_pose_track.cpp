// bench_pose_track: the HMD's pose per frame, today's full-frame detect + solve against the tag
// tracker (runtime/pose_tracker.hpp), side by side in one run, single thread (docs/BENCHMARKS.md
// "Pose tracking"):
//  - the demo session's HMD frames (fixtures/demo-session: 21 frames 0.5 s apart, MJPEG, truth);
//  - a simulated walk at 30 fps past the demo site's tags (tests/pose_track_walk.hpp: head scan,
//    read + photon noise, JPEG 85), with a stretch turned away from every tag and a tag hidden.
// Per method: per-frame ms mean / p50 / p99 / max (median and range over the runs), the pose's
// error against truth (mm, deg: mean and worst), frames without a pose, the tracker's fallbacks.
//   bench_pose_track [--demo DIR] [--frames N] [--runs R] [--no-walk] [--trackers (the tracker before and now only)]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <vector>

#include "../tests/pose_track_walk.hpp"
#include "bench_common.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/calib/registration.hpp"
#include "skyshade/calib/site_file.hpp"
#include "skyshade/runtime/pose_tracker.hpp"

namespace {

using namespace skyshade;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

bool g_verbose = false;  // --verbose: the tracker's choice per frame on stderr

struct Sequence {
  std::string name;
  calib::CameraModel hmd;
  std::vector<calib::SurveyedCorner> survey;
  std::vector<test::WalkFrame> frames;  // jpeg + truth
};

Sequence demo_sequence(const fs::path& dir) {
  Sequence s{"demo session (21 frames, 0.5 s apart)", calib::CameraModel::load((dir / "hmd.cameramodel").string()),
             calib::surveyed_corners(calib::load_site_file((dir / "site.json").string())), {}};
  std::ifstream in(dir / "recording" / "hmd_truth.jsonl");
  if (!in) throw std::runtime_error("no " + (dir / "recording" / "hmd_truth.jsonl").string());
  for (std::string line; std::getline(in, line);) {
    if (line.empty()) continue;
    const nlohmann::json j = nlohmann::json::parse(line);
    test::WalkFrame f;
    for (int k = 0; k < 16; ++k) f.T_enu_hmd.matrix()(k / 4, k % 4) = j["T_enu_hmd"][static_cast<std::size_t>(k)].get<double>();
    const fs::path jpg = dir / "recording" / "cam1" / "data" / (std::to_string(j["wall_ns"].get<std::int64_t>()) + ".jpg");
    f.jpeg = read_regular_file<std::vector<std::uint8_t>>(jpg.string(), 64u << 20, "HMD frame");
    s.frames.push_back(std::move(f));
  }
  return s;
}

// The demo's JPEGs were encoded from BGR (OpenCV's order): decoded back to RGB.
runtime::RgbImage decode_demo(const test::WalkFrame& f) {
  cv::Mat bgr = cv::imdecode(f.jpeg, cv::IMREAD_COLOR), rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  runtime::RgbImage out;
  out.width = rgb.cols, out.height = rgb.rows;
  out.rgb.assign(rgb.data, rgb.data + rgb.total() * 3);
  return out;
}

struct FrameResult {
  double ms = 0, ms_detect = 0, ms_pose = 0;
  bool tracked = false;
  bool ok = false;
  double err_mm = 0, err_deg = 0;
};

struct RunResult {
  std::vector<FrameResult> frames;
  runtime::PoseTrackerStats stats;
};

// kTrackedBefore: the tracker as it was before 2026-12-24 (a whole-frame periodic search, every
// lost frame searched: periodic_bands 1, lost_search_every 1), beside today's defaults.
enum class Method { kToday, kFullKept, kTracked, kTrackedBefore };
const char* name_of(Method m) {
  switch (m) {
    case Method::kToday: return "today: detect_tags + solve (HmdView::locate)";
    case Method::kFullKept: return "full frame, detector kept (PoseTracker::locate)";
    case Method::kTracked: return "tracked (PoseTracker::track)";
    case Method::kTrackedBefore: return "tracked, before 2026-12-24 (periodic full frame, every lost frame searched)";
  }
  return "?";
}

// Today's HmdView::locate, line for line: grey, a new detector per call, the seeded solve.
bool today(const Sequence& s, const runtime::RgbImage& rgb, std::optional<Eigen::Isometry3d>& last, Eigen::Isometry3d& T) {
  std::vector<calib::TagObservation> tags;
  const auto all = calib::detect_tags(runtime::to_gray(rgb), "tag36h11");
  if (g_verbose) {
    std::string ids;
    for (const auto& d : all) ids += " " + std::to_string(d.id);
    std::fprintf(stderr, "today: tags%s\n", ids.c_str());
  }
  for (const calib::TagDetection& d : all)
    if (std::any_of(s.survey.begin(), s.survey.end(), [&](const calib::SurveyedCorner& c) { return c.tag_id == d.id; }))
      tags.push_back({d.id, d.corners_px});
  if (tags.empty()) return last.reset(), false;
  const calib::HmdPoseResult r = calib::estimate_hmd_pose(s.hmd, tags, s.survey, {}, last);
  if (!r.ok()) return last.reset(), false;
  T = r.T_enu_hmd, last = T;
  return true;
}

RunResult run(const Sequence& s, Method m, bool demo_colours) {
  RunResult out;
  runtime::PoseTrackerOptions po;
  if (m == Method::kTrackedBefore) po.tracking.periodic_bands = 1, po.tracking.lost_search_every = 1;
  runtime::PoseTracker tracker(s.hmd, s.survey, po);
  std::optional<Eigen::Isometry3d> last;
  const bool tracks = m == Method::kTracked || m == Method::kTrackedBefore;
  for (const test::WalkFrame& f : s.frames) {
    const runtime::RgbImage rgb = demo_colours ? decode_demo(f) : test::decode_rgb(f);
    FrameResult fr;
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    const auto t0 = Clock::now();
    if (m == Method::kToday) {
      fr.ok = today(s, rgb, last, T);
    } else {
      const runtime::HmdPose p = tracks ? tracker.track(rgb) : tracker.locate(rgb, last);
      fr.ok = p.ok();
      T = p.result.T_enu_hmd;
      fr.tracked = p.source == runtime::PoseSource::kTracked;
      fr.ms_detect = p.ms_detect, fr.ms_pose = p.ms_pose;
      if (g_verbose && m == Method::kTracked)
        std::fprintf(stderr, "frame %3zu %-10s windows %d tags %d detect %.2f pose %.2f total %.2f ms used %d rms %.2f %s%s\n",
                     out.frames.size(), runtime::to_string(p.source), p.windows, p.tags_surveyed, p.ms_detect, p.ms_pose, p.ms_total,
                     p.result.used, p.result.rms_px, p.fallback.c_str(), p.ok() ? "" : (" / " + p.result.message).c_str());
      if (m == Method::kFullKept) last = fr.ok ? std::optional<Eigen::Isometry3d>(T) : std::nullopt;
    }
    fr.ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    if (fr.ok) {
      fr.err_mm = 1000 * (T.translation() - f.T_enu_hmd.translation()).norm();
      fr.err_deg = Eigen::AngleAxisd(T.rotation().transpose() * f.T_enu_hmd.rotation()).angle() * 180 / M_PI;
    }
    if (g_verbose) std::fprintf(stderr, "  method %d frame %zu error %.2f mm %.4f deg\n", static_cast<int>(m), out.frames.size(), fr.err_mm, fr.err_deg);
    out.frames.push_back(fr);
  }
  out.stats = tracker.stats();
  return out;
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const double x = p * static_cast<double>(v.size() - 1);
  const std::size_t i = static_cast<std::size_t>(x);
  return i + 1 < v.size() ? v[i] + (x - static_cast<double>(i)) * (v[i + 1] - v[i]) : v.back();
}

struct Row {
  double mean, p50, p99, max;
};

Row timing(const RunResult& r) {
  std::vector<double> ms;
  double sum = 0;
  for (const auto& f : r.frames) ms.push_back(f.ms), sum += f.ms;
  return {sum / static_cast<double>(ms.size()), percentile(ms, 0.5), percentile(ms, 0.99), percentile(ms, 1.0)};
}

// "median [lo-hi]" of one number over the runs.
std::string over_runs(const std::vector<double>& v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.2f [%.2f-%.2f]", percentile(v, 0.5), *std::min_element(v.begin(), v.end()),
                *std::max_element(v.begin(), v.end()));
  return b;
}

void compare(const Sequence& s, int runs, bool demo_colours, const std::vector<Method>& methods) {
  std::printf("\n### %s: %zu frames, %d runs\n\n", s.name.c_str(), s.frames.size(), runs);
  std::printf("| method | mean ms | p50 ms | p99 ms | max ms | error mm mean / worst | error deg mean / worst | no pose | tracked / full-frame (fallbacks: no history, periodic, tag lost, too few tags, poor solve) |\n");
  std::printf("| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
  std::map<Method, std::vector<RunResult>> all;
  for (int r = 0; r < runs; ++r)  // interleaved: the machine's load falls on every method alike
    for (Method m : methods) all[m].push_back(run(s, m, demo_colours));
  double today_mean = 0;
  char where[256] = "";
  for (Method m : methods) {
    std::vector<double> mean, p50, p99, mx;
    for (const RunResult& r : all[m]) {
      const Row t = timing(r);
      mean.push_back(t.mean), p50.push_back(t.p50), p99.push_back(t.p99), mx.push_back(t.max);
    }
    const RunResult& r0 = all[m].front();  // errors and counts are the same every run
    double mm = 0, worst_mm = 0, deg = 0, worst_deg = 0;
    int ok = 0;
    for (const auto& f : r0.frames)
      if (f.ok) ++ok, mm += f.err_mm, deg += f.err_deg, worst_mm = std::max(worst_mm, f.err_mm), worst_deg = std::max(worst_deg, f.err_deg);
    char counts[160] = "-";
    if (m == Method::kTracked || m == Method::kTrackedBefore) {
      const auto& st = r0.stats;
      std::snprintf(counts, sizeof counts, "%llu / %llu (%llu, %llu, %llu, %llu, %llu); band searches %llu, lost unsearched %llu",
                    static_cast<unsigned long long>(st.tracked), static_cast<unsigned long long>(st.frames - st.tracked),
                    static_cast<unsigned long long>(st.no_history), static_cast<unsigned long long>(st.periodic),
                    static_cast<unsigned long long>(st.tag_lost), static_cast<unsigned long long>(st.too_few_tags),
                    static_cast<unsigned long long>(st.poor_solve), static_cast<unsigned long long>(st.band_searches),
                    static_cast<unsigned long long>(st.lost_unsearched));
    }
    if (m == Method::kTracked) {
      double det = 0, pose = 0, fdet = 0, fpose = 0;
      int n = 0, nf = 0;
      for (const auto& f : r0.frames)
        if (f.tracked) ++n, det += f.ms_detect, pose += f.ms_pose;
        else if (f.ok) ++nf, fdet += f.ms_detect, fpose += f.ms_pose;
      std::snprintf(where, sizeof where, "tracked frames: windows + detection %.2f ms, solve %.2f ms (means); full frames: detection %.2f ms, solve %.2f ms (first run)",
                    n ? det / n : 0.0, n ? pose / n : 0.0, nf ? fdet / nf : 0.0, nf ? fpose / nf : 0.0);
    }
    const double med_mean = percentile(mean, 0.5);
    if (m == Method::kToday || today_mean == 0) today_mean = med_mean;  // the ratio to the first method run
    std::printf("| %s | %s (x%.2f) | %s | %s | %s | %.2f / %.2f | %.4f / %.4f | %d | %s |\n", name_of(m), over_runs(mean).c_str(),
                today_mean / med_mean, over_runs(p50).c_str(), over_runs(p99).c_str(), over_runs(mx).c_str(), ok ? mm / ok : 0.0,
                worst_mm, ok ? deg / ok : 0.0, worst_deg, static_cast<int>(r0.frames.size()) - ok, counts);
  }
  std::printf("\nWhere the tracker's time goes, %s.\n", where);
  std::fflush(stdout);
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const fs::path demo = bench::option(argc, argv, "--demo") ? bench::option(argc, argv, "--demo") : "fixtures/demo-session";
    const int runs = bench::option(argc, argv, "--runs") ? std::atoi(bench::option(argc, argv, "--runs")) : 3;
    const int frames = bench::option(argc, argv, "--frames") ? std::atoi(bench::option(argc, argv, "--frames")) : 300;
    g_verbose = bench::has_flag(argc, argv, "--verbose");
    if (runs < 1 || frames < 10) throw std::runtime_error("--runs >= 1, --frames >= 10");
    std::printf("bench_pose_track: one thread; ms per frame from the decoded RGB frame to the pose (grey conversion included)\n");
    // --trackers: only the tracker, before and now (the whole-frame methods are the slow part).
    const std::vector<Method> methods =
        bench::has_flag(argc, argv, "--trackers")
            ? std::vector<Method>{Method::kTrackedBefore, Method::kTracked}
            : std::vector<Method>{Method::kToday, Method::kFullKept, Method::kTrackedBefore, Method::kTracked};
    const Sequence d = demo_sequence(demo);
    compare(d, runs, true, methods);
    if (!bench::has_flag(argc, argv, "--no-walk")) {
      test::WalkOptions o;
      o.frames = frames;
      o.look_away_from = frames / 2, o.look_away_frames = frames / 10;  // tags out of view, then found again
      o.hide_tag = 3, o.hide_from = frames / 5, o.hide_frames = frames / 10;  // one tag occluded
      std::fprintf(stderr, "bench_pose_track: rendering %d walk frames...\n", frames);
      Sequence w{"simulated walk at 30 fps (head scan; " + std::to_string(o.look_away_frames) + " frames turned away from every tag, tag 3 hidden for " +
                     std::to_string(o.hide_frames) + ")",
                 d.hmd, test::survey_of(sim::demo_site().look), test::render_walk(d.hmd, o)};
      compare(w, runs, false, methods);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_pose_track: %s\n", e.what());
    return 1;
  }
  return 0;
}
