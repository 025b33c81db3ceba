// skyshade session simulate: a whole site session made by the project's own simulators, with
// exact truth (docs/SESSION.md "The demo session"): the site file (WGS84 origin at Asuka, the
// ground tags' surveyed corners, the pagoda's anchors), the scene (the procedural pagoda, a
// ground and a wall shadowing plane, the real wall as proxy geometry), and a recording of two
// cameras: the sky camera's raw brackets over a clear-to-overcast time-lapse and the HMD
// camera's MJPEG frames of the real scene (no pagoda) walking past the tags.
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <set>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "sky_timelapse.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/error.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/sim/demo_site.hpp"
#include "skyshade/sim/site_sim.hpp"

namespace skyshade::cli {
namespace {

using nlohmann::ordered_json;
namespace fs = std::filesystem;
using sim::DemoSite;
using sim::demo_site;

void write_file(const fs::path& path, const std::string& text) {
  write_file_replacing(path.string(), text, "session file");
}

ordered_json v3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

ordered_json matrix_json(const Eigen::Matrix4d& T) {
  ordered_json a = ordered_json::array();
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) a.push_back(T(r, c));
  return a;
}

// An OBJ of an axis-aligned box (the wall as proxy geometry, ENU).
std::string box_obj(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  std::string s = "# the demo's real wall (skyshade session simulate), ENU metres\n";
  for (int k = 0; k < 8; ++k) {
    char line[96];
    std::snprintf(line, sizeof line, "v %.3f %.3f %.3f\n", (k & 1) ? b.x() : a.x(), (k & 2) ? b.y() : a.y(),
                  (k & 4) ? b.z() : a.z());
    s += line;
  }
  // Faces with outward normals (1-based): -x, +x, -y, +y, -z, +z.
  s += "f 1 5 7 3\nf 2 4 8 6\nf 1 2 6 5\nf 3 7 8 4\nf 1 3 4 2\nf 5 6 8 7\n";
  return s;
}

ordered_json plane_json(const runtime::ShadowPlane& p) {
  return {{"name", p.name}, {"origin_enu", v3(p.origin_enu)}, {"u_axis", v3(p.u_axis)}, {"v_axis", v3(p.v_axis)},
          {"size_m", {p.size_m.x(), p.size_m.y()}}, {"texel_m", p.texel_m}};
}

// The scene file: the procedural pagoda, the ground and wall planes, the wall as proxy.
ordered_json scene_json(const DemoSite& site) {
  ordered_json scene;
  scene["format"] = "skyshade-scene";
  scene["format_version"] = 1;
  scene["comment"] = "skyshade session simulate: the procedural pagoda at the site origin, turned 15 deg";
  scene["model"] = "procedural:pagoda";
  scene["T_enu_model"] = matrix_json(site.T_enu_model);
  scene["planes"] = {plane_json(site.ground), plane_json(site.wall_face)};
  scene["proxy"] = "wall.obj";
  return scene;
}

// The site file: the origin, the tags' surveyed corners and the pagoda's anchors, the cameras.
ordered_json site_json(const SkyTimelapse& tl, const DemoSite& site) {
  ordered_json s;
  s["format"] = "skyshade-site";
  s["version"] = 1;
  s["name"] = "asuka-demo";
  s["comment"] = "made by skyshade session simulate; tag corners surveyed by total station (2 mm)";
  s["origin"] = {{"latitude_deg", tl.site.latitude_deg}, {"longitude_deg", tl.site.longitude_deg},
                 {"height_m", tl.site.height_m}, {"height_datum", "ellipsoidal"}};
  ordered_json cps = ordered_json::array();
  for (const sim::GroundTag& t : site.look.tags) {
    const auto corners = sim::ground_tag_corners_enu(t);
    for (int c = 0; c < 4; ++c)
      cps.push_back({{"name", "tag" + std::to_string(t.id) + "-c" + std::to_string(c)},
                     {"enu_m", v3(corners[static_cast<std::size_t>(c)])},
                     {"sigma_m", 0.002},
                     {"marks", {{"tag", {{"id", t.id}, {"corner", c}}}}}});
  }
  // The pagoda's footprint corners as surveyed anchors (its placement from control points).
  for (int k = 0; k < 4; ++k) {
    const Eigen::Vector4d pm((k & 1) ? 6.0 : -6.0, (k & 2) ? 6.0 : -6.0, 0, 1);
    const Eigen::Vector3d pe = (site.T_enu_model * pm).head<3>();
    cps.push_back({{"name", "pagoda-" + std::to_string(k)}, {"enu_m", v3(pe)}, {"sigma_m", 0.005},
                   {"marks", {{"model_anchor", {pm.x(), pm.y(), pm.z()}}}}});
  }
  s["control_points"] = cps;
  s["cameras"] = {{"sky", "sky.cameramodel"}, {"hmd", "hmd.cameramodel"}};
  s["sky_camera"] = {{"gravity_prior", {{"up_cam", {0, 0, 1}}, {"sigma_deg", 0.2}}}, {"heading_only", false},
                     {"heading_guess_deg", 0}};
  s["model_placement"] = {{"T_enu_model", matrix_json(site.T_enu_model)}};
  return s;
}

// The HMD camera's part of the command line.
struct HmdSimOptions {
  std::string model_path;
  int per_bracket = 3;  // frames after each sky bracket
  // 0: 0.5 s apart after each bracket's last frame (the demo's). > 0: a steady stream at this
  // rate from each bracket's start, as a headset camera runs while the sky camera brackets.
  double fps = 0;
  // Render every N-th frame; the frames between repeat it (the head held still for them): a
  // long session's thousands of frames in minutes. 1: every frame its own view.
  int render_every = 1;
  int quality = 92;     // JPEG
  int supersample = 3;
  // Stretches with no tag in view (item 5's long sessions: the pose lost and found again): the
  // walker looks away, south, over the last tags_lost_for_s of every tags_lost_every_s seconds
  // of the session's clock (0: never).
  double tags_lost_every_s = 0, tags_lost_for_s = 0;
};

// The HMD's frames, rendered and pushed after the sky's brackets, each with its truth line.
class HmdRecorder {
 public:
  HmdRecorder(capture::Recorder& recorder, const HmdSimOptions& o, const calib::CameraModel& hmd, const DemoSite& site,
              const std::vector<TimelapseBracket>& brackets)
      : recorder_(recorder), o_(o), site_(site), brackets_(brackets), info_(source_info()),
        cam_(recorder_.add_camera(info_, {{"pixel_format", "MJPEG"}, {"role", "hmd"}, {"camera_model", o.model_path},
                                          {"jpeg_quality", std::to_string(o.quality)}})),
        renderer_(hmd, o.supersample), total_(o.per_bracket * static_cast<int>(brackets.size())) {}

  // Every frame, in order; a progress line on stderr per frame.
  void record() {
    const auto t0 = std::chrono::steady_clock::now();
    for (std::size_t k = 0; k < brackets_.size(); ++k) {
      const sim::SkyEvaluator sky(brackets_[k].scene);
      const double white = sim::sky_irradiance(sky, Eigen::Vector3d::UnitZ(), 4096).mean();
      for (int j = 0; j < o_.per_bracket; ++j, ++done_) {
        record_frame(k, j, sky, white);
        const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        std::fprintf(stderr, "\rsession simulate: HMD frame %d/%d (%.1f s/frame)", done_ + 1, total_, el / (done_ + 1));
      }
    }
    if (total_) std::fprintf(stderr, "\n");
  }

  int total() const { return total_; }
  const std::string& truth_jsonl() const { return truth_; }

 private:
  static capture::SourceInfo source_info() {
    capture::SourceInfo info;
    info.camera_id = "sim:hmd";
    info.vendor = "skyshade";
    info.model = "site simulator";
    info.kind = "simulated";
    return info;
  }

  // A walk from the south-east to the south-west past the tags, looking at the pagoda.
  Eigen::Isometry3d pose(std::size_t k, bool tags_lost) const {
    const double u = total_ > 1 ? static_cast<double>(done_) / (total_ - 1) : 0.5;
    const Eigen::Vector3d eye(14 - 26 * u, -34 + 1.5 * std::sin(3 * M_PI * u), 1.7 + 0.05 * std::sin(17 * u));
    // Every tag lies north of the walk (y >= -30): looking south, none is in view.
    if (tags_lost) return sim::look_at(eye, eye + Eigen::Vector3d(3, -20, -1));
    // After the fourth bracket the walker looks east for a while: the wall leaves the view
    // (its recombination is skipped) and comes back (recombined then, for the sky it missed).
    const bool look_east = brackets_.size() >= 6 && k == 4;
    const Eigen::Vector3d target = look_east ? Eigen::Vector3d(30, -22, 1.5) : Eigen::Vector3d(-4 - 4 * u, 0, 5.5);
    return sim::look_at(eye, target);
  }

  std::vector<std::uint8_t> jpeg_of(const runtime::RgbImage& view) const {
    cv::Mat rgb(view.height, view.width, CV_8UC3, const_cast<std::uint8_t*>(view.rgb.data())), bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    std::vector<std::uint8_t> jpeg;
    if (!cv::imencode(".jpg", bgr, jpeg, {cv::IMWRITE_JPEG_QUALITY, o_.quality})) throw IoError("JPEG encoding failed");
    return jpeg;
  }

  // Frame j after bracket k: rendered, encoded, its truth line appended, pushed.
  void record_frame(std::size_t k, int j, const sim::SkyEvaluator& sky, double white) {
    // After the bracket, 0.5 s apart: the sun moves < 0.01 deg, the bracket's sky is the truth.
    // At a steady rate the frames start with the bracket (the sky then was the bracket's too).
    const std::int64_t dt_ns = o_.fps > 0 ? static_cast<std::int64_t>(std::llround(j * 1e9 / o_.fps))
                                          : brackets_[k].duration_ns + static_cast<std::int64_t>(j) * 500'000'000;
    const double t_s = static_cast<double>(brackets_[k].wall_ns + dt_ns - brackets_.front().wall_ns) * 1e-9;
    const bool tags_lost = o_.tags_lost_every_s > 0 && std::fmod(t_s, o_.tags_lost_every_s) >= o_.tags_lost_every_s - o_.tags_lost_for_s;
    // A new view every render_every frames and at every bracket (its sky is new).
    if (j == 0 || done_ % o_.render_every == 0) {
      last_pose_ = pose(k, tags_lost);
      const runtime::RgbImage view = renderer_.render(last_pose_, site_.look, sky, white);
      last_size_ = {view.width, view.height};
      last_jpeg_ = jpeg_of(view);
      last_tags_lost_ = tags_lost;
    }
    const Eigen::Isometry3d& T_enu_hmd = last_pose_;
    capture::Frame f;
    f.camera_id = info_.camera_id;
    f.sequence = sequence_++;
    f.format = capture::PixelFormat::Mjpeg;
    f.width = last_size_[0], f.height = last_size_[1];
    f.bits_per_sample = 8;
    f.data = last_jpeg_;
    f.exposure_requested_s = f.exposure_readback_s = 0.002;
    f.t.wall_ns = brackets_[k].wall_ns + dt_ns;
    f.t.host_monotonic_ns = f.t.device_ns = f.t.wall_ns - brackets_.front().wall_ns;
    ordered_json line;
    line["sequence"] = f.sequence;
    line["wall_ns"] = f.t.wall_ns;
    line["bracket_id"] = k;
    line["T_enu_hmd"] = matrix_json(T_enu_hmd.matrix());
    if (last_tags_lost_) line["tags_in_view"] = false;  // only with --tags-lost-every: the default output is unchanged
    const sim::SkyScene& sc = brackets_[k].scene;
    line["sky"] = {{"cie_type", sc.cie_type}, {"sun_dir_enu", v3(sc.sun_dir_enu)}, {"sun_visible", sc.sun_visible},
                   {"sun_illuminance_lux", sc.sun_illuminance_lux}, {"zenith_luminance_cd_m2", sc.zenith_luminance_cd_m2},
                   {"white_lux", white}};
    truth_ += json_text(line) + "\n";
    if (recorder_.push(cam_, std::move(f)) != capture::PushResult::Queued)
      throw IoError("recorder dropped HMD frame " + std::to_string(done_) + ": " + recorder_.stats().stop_reason);
  }

  capture::Recorder& recorder_;
  const HmdSimOptions& o_;
  const DemoSite& site_;
  const std::vector<TimelapseBracket>& brackets_;
  const capture::SourceInfo info_;
  const int cam_;  // added before the renderer is made, as it always was
  const sim::SiteRenderer renderer_;
  const int total_;
  Eigen::Isometry3d last_pose_ = Eigen::Isometry3d::Identity();
  std::array<int, 2> last_size_{0, 0};
  std::vector<std::uint8_t> last_jpeg_;
  bool last_tags_lost_ = false;
  int done_ = 0;
  std::uint64_t sequence_ = 0;
  std::string truth_;
};

}  // namespace

int run_session_simulate(const Argv& argv) {
  std::set<std::string> options(sky_timelapse_options().begin(), sky_timelapse_options().end());
  for (const char* o : {"out", "hmd-model", "hmd-frames", "hmd-fps", "hmd-render-every", "jpeg-quality", "hmd-supersample",
                        "tags-lost-every", "tags-lost-for"})
    options.insert(o);
  const Args args(argv, options, {"no-noise", "json"});
  args.allow_positionals(0);
  const fs::path out = args.required("out");
  double lost_every_s = 0, lost_for_s = 0;  // checked before anything is written
  if (args.value("tags-lost-every") || args.value("tags-lost-for")) {
    lost_every_s = args.number("tags-lost-every", {0.001, 1e6});
    lost_for_s = args.number("tags-lost-for", {0.001, 1e6});
    if (!(lost_for_s < lost_every_s))
      throw UsageError("--tags-lost-for " + format_value(lost_for_s) + " must be shorter than --tags-lost-every " +
                       format_value(lost_every_s));
  }
  if (fs::exists(out / "recording")) throw IoError("'" + (out / "recording").string() + "' exists; give a new --out");
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw IoError("cannot create '" + out.string() + "': " + ec.message());
  const SkyTimelapse tl = sky_timelapse_from_args(args);
  HmdSimOptions ho;
  ho.model_path = args.required("hmd-model");
  const calib::CameraModel hmd = calib::CameraModel::load(ho.model_path);
  ho.per_bracket = args.int_or("hmd-frames", 3, 0, 1000);  // per bracket
  ho.fps = args.number_or("hmd-fps", 0, Range::between(0, 240));
  ho.render_every = args.int_or("hmd-render-every", 1, 1, 1000);
  if (ho.fps > 0 && ho.per_bracket > ho.fps * tl.interval_s + 1e-9)
    throw UsageError("--hmd-frames " + std::to_string(ho.per_bracket) + " at --hmd-fps " + format_value(ho.fps) +
                     " do not fit between brackets --interval-s " + format_value(tl.interval_s) + " apart");
  ho.quality = args.int_or("jpeg-quality", 92, 50, 100);
  ho.supersample = args.int_or("hmd-supersample", 3, 1, 16);
  ho.tags_lost_every_s = lost_every_s, ho.tags_lost_for_s = lost_for_s;
  const DemoSite site = demo_site();

  // Cameras beside the session, so the site file is self-contained.
  fs::copy_file(tl.camera_model_path, out / "sky.cameramodel", fs::copy_options::overwrite_existing);
  fs::copy_file(ho.model_path, out / "hmd.cameramodel", fs::copy_options::overwrite_existing);
  write_file(out / "wall.obj", box_obj(site.wall_min, site.wall_max));
  write_file(out / "scene.json", json_text(scene_json(site), 2) + "\n");
  write_file(out / "site.json", json_text(site_json(tl, site), 2) + "\n");

  // The recording: the sky first (its writer thread runs while the HMD frames render).
  capture::RecorderOptions ro;
  ro.push_wait = std::chrono::seconds(60);
  capture::Recorder recorder((out / "recording").string(), ro);
  std::string truth_lines;
  const std::vector<TimelapseBracket> brackets = sim::record_sky_timelapse(recorder, tl, &truth_lines, print_sky_record_progress);
  HmdRecorder hmd_frames(recorder, ho, hmd, site, brackets);
  hmd_frames.record();
  const int total = hmd_frames.total();
  const capture::RecorderStats stats = recorder.close();
  if (stats.stopped) throw IoError("recording stopped early: " + stats.stop_reason);
  tl.camera.radiometry.save((out / "recording" / "radiometry.json").string());
  write_file(out / "recording" / "truth.jsonl", truth_lines);
  write_file(out / "recording" / "hmd_truth.jsonl", hmd_frames.truth_jsonl());
  if (args.flag("json")) {
    ordered_json j;
    j["out"] = out.string();
    j["brackets"] = brackets.size();
    j["hmd_frames"] = total;
    j["frames_written"] = stats.frames_written;
    j["bytes_written"] = stats.bytes_written;
    std::printf("%s\n", json_text(j).c_str());
  } else {
    std::printf("session           %zu sky brackets, %d HMD frames (%.1f MB) in %s\n", brackets.size(), total,
                static_cast<double>(stats.bytes_written) / 1e6, out.string().c_str());
    std::printf("beside it         site.json, scene.json, wall.obj, sky/hmd.cameramodel; recording/truth.jsonl, hmd_truth.jsonl\n");
  }
  return 0;
}

}  // namespace skyshade::cli

namespace skyshade::cli {
int run_session(const Argv& argv) {
  if (!argv.empty() && argv[0] == "simulate") return run_session_simulate(Argv(argv.begin() + 1, argv.end()));
  throw UsageError(argv.empty() ? "session: missing the action (simulate)" : "session: unknown action '" + argv[0] + "'");
}
}  // namespace skyshade::cli
