// End to end (issue #7, item 5): the demo session replayed by `skyshade replay` (the product's
// own loop: sky brackets -> S_i and the sun -> recombination -> shading -> composite over each
// HMD frame, the pose from the surveyed tags), its composited frames against the simulator's
// truth, and its per-frame work, side by side with the loop without skips (every bracket
// recombined and re-shaded, every plane every frame) in the same run.
//   Truth per sample pixel (a grid every --grid px): the true camera pose's ray hits a shadowing
//   plane at p; alpha_true = sim::true_attenuation(p) over the true sky of that frame (CIE
//   sky + sun disc, >= 1024 stratified directions + 64 disc rays, the wall as real proxy
//   geometry, the pagoda as the model). Measured: alpha = 1 - out / background (linear, the
//   mean over R, G, B) from the composited PNG and the recorded frame. Left out: samples on
//   the model or within 2 px of it (by the true pose), on a background darker than 0.02
//   (tag ink: the ratio is 8-bit noise there).
//   Reported per run: RMS and p99 of alpha_measured - alpha_true over all plane samples and
//   over the shadowed ones (either alpha > 0.01), the work per frame (mean, p95, max) and by
//   stage. The heading from a 30-minute sun track is bench_registration's (docs/BENCHMARKS.md).
//   The truth is the mean over --subpixel^2 points of the pixel (a camera's pixel integrates).
//   The sky thread (issue 24): the same recording through today's loop (--sky-thread off: the sky's
//   work on the HMD frame's path), the threaded loop (the default: deterministic, each frame waits
//   for its bracket's sky) and the sky thread at nice 0 instead of 10, interleaved --repeat times: per loop the median and range over the
//   repeats of the HMD frame's work, the pose, the wait for the sky, and the run's wall time.
//   --loops-only prints that table and skips the truth (minutes per frame).
//   bench_session SKYSHADE_EXE SESSION_DIR [--grid PX (16)] [--directions N (1024)] [--subpixel S (2)]
//                 [--frames K (all)] [--out DIR (/tmp/bench_session)] [--repeat R (1)] [--loops-only] [--json]
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "bench_common.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/sim/sky_simulator.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/sim/site_sim.hpp"

namespace fs = std::filesystem;
using Eigen::Vector3d;
using nlohmann::json;

namespace {

double srgb_lin(int v) { return skyshade::sim::srgb_decode(v / 255.0); }

struct Errors {
  std::vector<double> all, shadowed;
  static double rms(const std::vector<double>& v) {
    double s = 0;
    for (double x : v) s += x * x;
    return v.empty() ? 0 : std::sqrt(s / static_cast<double>(v.size()));
  }
  static double mean(const std::vector<double>& v) {
    double s = 0;
    for (double x : v) s += x;
    return v.empty() ? 0 : s / static_cast<double>(v.size());
  }
  static double p99(std::vector<double> v) {
    if (v.empty()) return 0;
    for (double& x : v) x = std::abs(x);
    std::sort(v.begin(), v.end());
    return v[std::min(v.size() - 1, static_cast<std::size_t>(0.99 * static_cast<double>(v.size())))];
  }
};

// One loop's replays: its flags, the first repeat's JSON (its frames are the truth's), every
// repeat's, and its alpha errors against the truth.
struct Run {
  const char* name;
  std::string flags;
  json result;
  Errors err;
  std::vector<json> reps;
};

// Median [min, max] over the repeats of one number of the run's JSON.
template <class Run, class Get>
std::string median_range(const Run& run, Get get) {
  std::vector<double> v;
  for (const json& j : run.reps) v.push_back(get(j));
  std::sort(v.begin(), v.end());
  char s[96];
  if (v.size() == 1) std::snprintf(s, sizeof s, "%.1f", v[0]);
  else std::snprintf(s, sizeof s, "%.1f [%.1f, %.1f]", v[v.size() / 2], v.front(), v.back());
  return s;
}

// The loops side by side (issue 24 item 2): today's, the threaded one, its variants.
template <class Run>
void print_loops_table(const std::vector<Run>& runs, int repeats) {
  std::printf("Loops, median [min, max] over %d interleaved repeat(s), ms per HMD frame (composited frames):\n\n", repeats);
  std::printf("| loop | work mean | work p95 | work max | pose mean | waited for the sky, mean | work + pose + wait, mean | wall s |\n");
  std::printf("| --- | --- | --- | --- | --- | --- | --- | --- |\n");
  auto ms = [](const json& j, const char* stage, const char* stat) {
    const json& v = j["hmd"]["ms"][stage];
    return v.is_null() ? 0.0 : v[stat].get<double>();
  };
  // The wait is in hmd.jsonl only (per frame); its mean over the run comes from the JSON's
  // frames: work + pose + wait is the HMD thread's time per frame.
  for (const Run& r : runs) {
    std::printf("| %s | %s | %s | %s | %s | %s | %s | %s |\n", r.name,
                median_range(r, [&](const json& j) { return ms(j, "work", "mean"); }).c_str(),
                median_range(r, [&](const json& j) { return ms(j, "work", "p95"); }).c_str(),
                median_range(r, [&](const json& j) { return ms(j, "work", "max"); }).c_str(),
                median_range(r, [&](const json& j) { return ms(j, "locate", "mean"); }).c_str(),
                median_range(r, [&](const json& j) { return ms(j, "sky_wait", "mean"); }).c_str(),
                median_range(r, [&](const json& j) { return ms(j, "work", "mean") + ms(j, "locate", "mean") + ms(j, "sky_wait", "mean"); }).c_str(),
                median_range(r, [&](const json& j) { return j["timings_ms"]["wall"].get<double>() / 1000; }).c_str());
  }
  std::printf("\n");
}


// The simulator's truth per HMD frame (sequence -> its line of hmd_truth.jsonl).
std::map<std::uint64_t, json> read_hmd_truth(const fs::path& session) {
  std::map<std::uint64_t, json> truth;
  std::ifstream in(session / "recording" / "hmd_truth.jsonl");
  for (std::string line; std::getline(in, line);)
    if (!line.empty()) {
      json j = json::parse(line);
      truth[j["sequence"].get<std::uint64_t>()] = j;
    }
  return truth;
}

// Sequence -> the recorded JPEG of that HMD frame (the file name is its wall_ns: recording format).
std::map<std::uint64_t, std::string> recorded_backgrounds(const fs::path& session, const std::map<std::uint64_t, json>& truth) {
  std::map<std::int64_t, std::uint64_t> by_wall;
  for (const auto& [seq, t] : truth) by_wall[t["wall_ns"].get<std::int64_t>()] = seq;
  std::map<std::uint64_t, std::string> background;
  for (const auto& e : fs::directory_iterator(session / "recording" / "cam1" / "data")) {
    const std::int64_t w = std::stoll(e.path().stem().string());
    if (const auto it = by_wall.find(w); it != by_wall.end()) background[it->second] = e.path().string();
  }
  return background;
}

// What the truth of one frame needs: the scene's casters, the HMD lens, the sampling.
struct TruthContext {
  const skyshade::runtime::Scene& scene;
  const skyshade::runtime::RayCaster& model_caster;
  const skyshade::runtime::RayCaster& proxy_caster;
  const skyshade::calib::CameraModel& hmd;
  int grid, directions, subpixel;
};

// One composited frame against the truth: on a grid of pixels off the model, the attenuation
// every loop's output shows against the true one over the pixel's area, into each run's errors.
void compare_frame_with_truth(const TruthContext& tc, std::uint64_t seq, const json& t, const cv::Mat& bg,
                              const std::vector<cv::Mat>& outs, std::vector<Run>& runs) {
  Eigen::Matrix4d T;
  for (int k = 0; k < 16; ++k) T(k / 4, k % 4) = t["T_enu_hmd"][static_cast<std::size_t>(k)].get<double>();
  skyshade::sim::SkyScene sky;
  sky.cie_type = t["sky"]["cie_type"].get<int>();
  const auto& sd = t["sky"]["sun_dir_enu"];
  sky.sun_dir_enu = Vector3d(sd[0].get<double>(), sd[1].get<double>(), sd[2].get<double>()).normalized();
  sky.sun_visible = t["sky"]["sun_visible"].get<bool>();
  sky.sun_illuminance_lux = t["sky"]["sun_illuminance_lux"].get<double>();
  sky.zenith_luminance_cd_m2 = t["sky"]["zenith_luminance_cd_m2"].get<double>();
  const skyshade::sim::SkyEvaluator eval(sky);
  const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
  const Vector3d eye = T.topRightCorner<3, 1>();
  const int grid = tc.grid, subpixel = tc.subpixel;
  for (int y = grid / 2; y < tc.hmd.height_px(); y += grid)
    for (int x = grid / 2; x < tc.hmd.width_px(); x += grid) {
      // The true ray, and 4 neighbours 2 px away: on or next to the model -> left out.
      bool near_model = false;
      std::vector<Eigen::Vector2d> px = {{x, y}, {x - 2, y}, {x + 2, y}, {x, y - 2}, {x, y + 2}};
      std::vector<skyshade::calib::PointStatus> st;
      const std::vector<Vector3d> rays = tc.hmd.unproject(px, &st);
      for (std::size_t k = 0; k < rays.size(); ++k)
        if (st[k] == skyshade::calib::PointStatus::kOk &&
            tc.model_caster.occluded(eye.cast<float>(), (R * rays[k]).normalized().cast<float>()))
          near_model = true;
      if (near_model || st[0] != skyshade::calib::PointStatus::kOk) continue;
      const Vector3d d = (R * rays[0]).normalized();
      // The nearest plane the ray meets (from its front), within its rectangle.
      double best = 1e300;
      Vector3d hit = Vector3d::Zero(), normal = Vector3d::UnitZ();
      for (const auto& pl : tc.scene.planes) {
        const Vector3d n = pl.normal();
        const double den = d.dot(n);
        if (den >= 0) continue;
        const double tt = (pl.origin_enu - eye).dot(n) / den;
        if (!(tt > 0 && tt < best)) continue;
        const Vector3d h = eye + tt * d - pl.origin_enu;
        const double u = h.dot(pl.u_axis), v = h.dot(pl.v_axis);
        if (u < 0 || v < 0 || u > pl.size_m.x() || v > pl.size_m.y()) continue;
        best = tt, hit = eye + tt * d, normal = n;
      }
      if (best > 1e299) continue;
      const cv::Vec3b b = bg.at<cv::Vec3b>(y, x);
      double blin = 0;
      for (int c = 0; c < 3; ++c) blin += srgb_lin(b[c]) / 3;
      if (blin < 0.02) continue;
      // The truth over the pixel's area (what the camera's pixel integrates): sub x sub points
      // of the pixel, each ray to its own point of the plane.
      skyshade::sim::AttenuationTruthOptions to;
      to.directions = tc.directions;
      double a_true = 0;
      int used = 0;
      for (int sy = 0; sy < subpixel; ++sy)
        for (int sx = 0; sx < subpixel; ++sx) {
          const Eigen::Vector2d qs(x - 0.5 + (sx + 0.5) / subpixel, y - 0.5 + (sy + 0.5) / subpixel);
          std::vector<skyshade::calib::PointStatus> st1;
          const Vector3d r1 = tc.hmd.unproject(std::vector<Eigen::Vector2d>{qs}, &st1)[0];
          if (st1[0] != skyshade::calib::PointStatus::kOk) continue;
          const Vector3d d1 = (R * r1).normalized();
          const double den = d1.dot(normal);
          if (!(den < 0)) continue;
          const Vector3d p1 = eye + ((hit - eye).dot(normal) / den) * d1;
          a_true += skyshade::sim::true_attenuation(p1, normal, tc.model_caster, tc.proxy_caster, eval, to,
                                                    seq * 1000003ULL + static_cast<std::uint64_t>((y * 4096 + x) * 16 + sy * 4 + sx))
                        .mean();
          ++used;
        }
      if (used == 0) continue;
      a_true /= used;
      for (std::size_t r = 0; r < runs.size(); ++r) {
        const cv::Vec3b o = outs[r].at<cv::Vec3b>(y, x);
        double a = 0;
        for (int c = 0; c < 3; ++c) a += (1 - srgb_lin(o[c]) / std::max(1e-6, srgb_lin(b[c]))) / 3;
        runs[r].err.all.push_back(a - a_true);
        if (a > 0.01 || a_true > 0.01) runs[r].err.shadowed.push_back(a - a_true);
      }
    }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: bench_session SKYSHADE_EXE SESSION_DIR [--grid PX] [--directions N] [--frames K] [--out DIR] [--json]\n");
    return 2;
  }
  try {
    const std::string exe = argv[1];
    const fs::path session = argv[2];
    const int grid = std::stoi(skyshade::bench::option_or(argc, argv, "--grid", "16"));
    const int directions = std::stoi(skyshade::bench::option_or(argc, argv, "--directions", "1024"));
    const int max_frames = std::stoi(skyshade::bench::option_or(argc, argv, "--frames", "100000"));
    const int subpixel = std::stoi(skyshade::bench::option_or(argc, argv, "--subpixel", "2"));
    const fs::path out = skyshade::bench::option_or(argc, argv, "--out", "/tmp/bench_session");
    fs::create_directories(out);
    const std::string q = "'";
    const std::string basis = (out / "pagoda.basis").string();
    const std::string s = session.string();
    if (!fs::exists(basis)) {
      std::fprintf(stderr, "bench_session: baking the basis ...\n");
      std::system((q + exe + q + " bake --scene " + q + s + "/scene.json' --dome geodesic:8 --samples 4 --out " + q + basis + q + " >/dev/null").c_str());
    }
    // The loops, same recording, same machine, one after the other.
    const std::string truth_poses = " --poses '" + s + "/recording/hmd_truth.jsonl'";
    std::vector<Run> runs = {{"skyshade (skips on, pose from tags, sky thread)", "", {}, {}, {}},
                             {"no skips (every bracket, every plane)", " --no-skip", {}, {}, {}},
                             {"skips on, true pose (the pose's share)", truth_poses, {}, {}, {}},
                             {"true pose, pinhole supersample 1.5", truth_poses + " --supersample 1.5", {}, {}, {}},
                             {"today's loop (--sky-thread off)", " --sky-thread off", {}, {}, {}},
                             {"sky thread at nice 0 (--sky-nice 0)", " --sky-nice 0", {}, {}, {}}};
    const bool loops_only = skyshade::bench::has_flag(argc, argv, "--loops-only");
    const int repeats = std::max(1, std::stoi(skyshade::bench::option_or(argc, argv, "--repeat", "1")));
    for (int k = 0; k < repeats; ++k)
      for (std::size_t r = 0; r < runs.size(); ++r) {  // interleaved: a slower minute of the machine hits every loop
        const fs::path o = out / ("run" + std::to_string(r) + (k ? "-" + std::to_string(k) : std::string()));
        fs::remove_all(o);
        const std::string cmd = q + exe + q + " replay " + q + s + "/recording' --site " + q + s + "/site.json' --scene " + q + s +
                                "/scene.json' --basis " + q + basis + q + " --max-sky-age-s 3600 --quiet --json --out " + q +
                                o.string() + q + runs[r].flags + (k ? " --no-frames" : "");
        std::fprintf(stderr, "bench_session: %s (%d of %d)\n", runs[r].name, k + 1, repeats);
        runs[r].reps.push_back(json::parse(skyshade::bench::last_line_of(cmd)));
        if (k == 0) runs[r].result = runs[r].reps.back();
      }
    print_loops_table(runs, repeats);
    if (loops_only) return 0;

    // Truth for every composited frame of the first run (the second composites the same frames).
    const skyshade::runtime::Scene scene = skyshade::runtime::read_scene((session / "scene.json").string());
    const skyshade::runtime::Mesh model = scene.model_enu();
    const skyshade::runtime::RayCaster model_caster(model), proxy_caster(scene.proxy_enu);
    const skyshade::calib::CameraModel hmd = skyshade::calib::CameraModel::load((session / "hmd.cameramodel").string());
    const TruthContext tc{scene, model_caster, proxy_caster, hmd, grid, directions, subpixel};
    const std::map<std::uint64_t, json> truth = read_hmd_truth(session);
    const std::map<std::uint64_t, std::string> background = recorded_backgrounds(session, truth);
    std::ifstream hmd_lines(out / "run0" / "hmd.jsonl");
    int done = 0;
    double truth_s = 0;
    for (std::string line; std::getline(hmd_lines, line) && done < max_frames;) {
      const json f = json::parse(line);
      if (f["state"] != "composited") continue;
      const std::uint64_t seq = f["sequence"].get<std::uint64_t>();
      const json& t = truth.at(seq);
      const cv::Mat bg = cv::imread(background.at(seq), cv::IMREAD_COLOR);
      std::vector<cv::Mat> outs;
      for (std::size_t r = 0; r < runs.size(); ++r)
        outs.push_back(cv::imread((out / ("run" + std::to_string(r)) / f["out"].get<std::string>()).string(), cv::IMREAD_COLOR));
      const auto t0 = std::chrono::steady_clock::now();
      compare_frame_with_truth(tc, seq, t, bg, outs, runs);
      if (skyshade::bench::has_flag(argc, argv, "--per-frame")) {
        for (std::size_t r = 0; r < runs.size(); ++r) {
          const auto& e = runs[r].err.shadowed;
          std::fprintf(stderr, "frame %llu cie %d run %zu: shadowed so far %zu, RMS %.3f %%, bias %+.3f %%\n",
                       static_cast<unsigned long long>(seq), t["sky"]["cie_type"].get<int>(), r, e.size(), 100 * Errors::rms(e),
                       100 * Errors::mean(e));
        }
      }
      truth_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      ++done;
      std::fprintf(stderr, "\rbench_session: truth for frame %d (%.1f s/frame)", done, truth_s / done);
    }
    std::fprintf(stderr, "\n");

    std::printf("End to end on %s: %d composited HMD frames (1280x720), truth on a %d px grid, %d directions\n\n",
                s.c_str(), done, grid, directions);
    std::printf("| loop | work/frame mean ms | p95 | max | S_i+sun | recomb. | shading | composite | alpha RMS (all) | RMS (shadowed) | bias (shadowed) | p99 (shadowed) | samples |\n");
    std::printf("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    json js = json::array();
    for (const Run& r : runs) {
      const json& h = r.result["hmd"];
      std::printf("| %s | %.1f | %.1f | %.1f | %.2f | %.2f | %.2f | %.2f | %.3f %% | %.3f %% | %+.3f %% | %.2f %% | %zu / %zu |\n", r.name,
                  h["ms"]["work"]["mean"].get<double>(), h["ms"]["work"]["p95"].get<double>(), h["ms"]["work"]["max"].get<double>(),
                  h["ms"]["sky"]["mean"].get<double>(), h["ms"]["recombine"]["mean"].get<double>(),
                  h["ms"]["shade"]["mean"].get<double>(), h["ms"]["composite"]["mean"].get<double>(),
                  100 * Errors::rms(r.err.all), 100 * Errors::rms(r.err.shadowed), 100 * Errors::mean(r.err.shadowed),
                  100 * Errors::p99(r.err.shadowed),
                  r.err.shadowed.size(), r.err.all.size());
      js.push_back({{"loop", r.name}, {"hmd", h}, {"alpha_rms_all", Errors::rms(r.err.all)},
                    {"alpha_rms_shadowed", Errors::rms(r.err.shadowed)}, {"alpha_p99_shadowed", Errors::p99(r.err.shadowed)},
                    {"samples", r.err.all.size()}, {"samples_shadowed", r.err.shadowed.size()}});
    }
    const json& h0 = runs[0].result["hmd"];
    const json& h1 = runs[1].result["hmd"];
    std::printf("\nskips: work mean %.2fx, p95 %.2fx of the loop without them; pose lost %d frame(s); worst pose error %.1f mm, %.3f deg\n",
                h0["ms"]["work"]["mean"].get<double>() / std::max(1e-9, h1["ms"]["work"]["mean"].get<double>()),
                h0["ms"]["work"]["p95"].get<double>() / std::max(1e-9, h1["ms"]["work"]["p95"].get<double>()),
                h0["pose_lost"].get<int>(), 1000 * h0["worst_pose_error"]["position_m"].get<double>(),
                h0["worst_pose_error"]["rotation_deg"].get<double>());
    std::printf("goals: work <= 33 ms per frame, shadow attenuation RMS <= 2 %%\n");
    if (skyshade::bench::has_flag(argc, argv, "--json")) std::printf("%s\n", json{{"runs", js}}.dump().c_str());
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_session: %s\n", e.what());
    return 1;
  }
}
