// The session loop (docs/SESSION.md): the sky half (brackets -> runtime::SessionEngine) and the
// HMD half (frames -> pose -> planes in view -> shading -> composite), their per-frame records,
// the report and its plots.
#include "skyshade/session/loop.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cerrno>
#include <cstdarg>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <sched.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <thread>
#include <deque>
#include <mutex>
#include <condition_variable>
#include <unistd.h>

#include "plots.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/site_file.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/hmd_view.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/session/dome_plot.hpp"
#include "skyshade/session/recorded_frames.hpp"
#include "skyshade/session/sky_snapshot.hpp"
#include "skyshade/session/truth.hpp"

namespace skyshade::session {

std::uint64_t fnv1a(const std::uint8_t* data, std::size_t size) {
  std::uint64_t h = 1469598103934665603ull;
  for (std::size_t i = 0; i < size; ++i) h = (h ^ data[i]) * 1099511628211ull;
  return h;
}

void SessionLoopOptions::validate() const {
  auto need = [](const std::string& v, const char* what) {
    if (v.empty()) throw InvalidArgument(std::string("session: ") + what + " is required (empty)");
  };
  need(out_dir, "out_dir");
  need(sky_model, "sky_model");
  need(radiometry, "radiometry");
  need(basis, "basis");
  auto in = [](double v, double lo, double hi, bool lo_open, const char* what) {
    if (!std::isfinite(v) || v < lo || v > hi || (lo_open && v == lo))
      throw InvalidArgument(std::string("session: ") + what + " " + format_value(v) + " is out of range");
  };
  if (stride_px != -1 && (stride_px < 1 || stride_px > 64))
    throw InvalidArgument("session: stride_px " + std::to_string(stride_px) + " is not -1 (auto) or 1..64");
  if (threads < 0 || threads > 1024) throw InvalidArgument("session: threads " + std::to_string(threads) + " is not 0..1024");
  in(sky_unchanged_relative, 0, 1, false, "sky_unchanged_relative");
  in(max_sky_age_s, 0, 1e300, false, "max_sky_age_s");
  in(albedo, 0, 1, false, "albedo");
  in(supersample, 0.25, 8, false, "supersample");
  in(budget_ms, 0, 1e300, true, "budget_ms");
  if (!R_enu_cam.allFinite()) throw InvalidArgument("session: R_enu_cam is not finite");
  in(first_sky_wait_s, 0, 3600, false, "first_sky_wait_s");
  if (sky_nice < 0 || sky_nice > 19) throw InvalidArgument("session: sky_nice " + std::to_string(sky_nice) + " is not 0..19");
}

namespace {

using nlohmann::ordered_json;

// JSON text for the records. File names are bytes, not necessarily UTF-8: invalid sequences
// become U+FFFD instead of nlohmann's type_error 316.
std::string json_text(const ordered_json& j) { return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace); }

ordered_json vec3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

// A progress line on stderr written over the one before it (\r), padded to the widest line so
// far so that no tail of a longer earlier line shows; `newline` keeps it (a note) and starts the next.
__attribute__((format(printf, 2, 3))) void progress_line(bool newline, const char* format, ...) {
  static std::mutex m;  // the sky thread's lines and the HMD half's share stderr
  std::lock_guard lock(m);
  static int widest = 0;
  char text[512];
  va_list args;
  va_start(args, format);
  const int n = std::vsnprintf(text, sizeof text, format, args);
  va_end(args);
  const int width = std::min(n < 0 ? 0 : n, static_cast<int>(sizeof text) - 1);
  std::fprintf(stderr, "\r%-*s%s", std::max(widest, width), text, newline ? "\n" : "");
  widest = newline ? 0 : std::max(widest, width);
}

runtime::SessionOptions engine_options(const SessionLoopOptions& o) {
  runtime::SessionOptions so;
  so.sky_table.stride_px = o.stride_px;
  so.measure.threads = o.threads;
  so.sky_unchanged_relative = o.sky_unchanged_relative;
  so.max_sky_age_s = o.max_sky_age_s;
  if (o.no_skip) so.sky_unchanged_relative = so.sun_unchanged_relative = so.sun_unchanged_deg = 0;
  return so;
}

// The session loop's state: the sky half (brackets -> engine) and the HMD half (frames -> pose
// -> shading -> composite), their per-frame records and the totals for the report. Members in
// the order the loop first set them up (and so tears them down).
// pin_threads: the calling (HMD) thread on the first CPU it may use, the second left for the sky
// thread; the caller's own affinity comes back at the end of the loop (RAII). Not pinned with
// fewer than 2 CPUs or when the kernel refuses (a preference, as the nice is).
class ThreadPinning {
 public:
  explicit ThreadPinning(bool wanted) {
    if (!wanted || ::sched_getaffinity(0, sizeof saved_, &saved_) != 0) return;
    int first = -1;
    for (int cpu = 0; cpu < CPU_SETSIZE && sky_cpu_ < 0; ++cpu)
      if (CPU_ISSET(cpu, &saved_)) (first < 0 ? first : sky_cpu_) = cpu;
    if (sky_cpu_ < 0) return;
    cpu_set_t one;
    CPU_ZERO(&one);
    CPU_SET(first, &one);
    if (::sched_setaffinity(0, sizeof one, &one) != 0) sky_cpu_ = -1;
    else pinned_ = true;
  }
  ~ThreadPinning() {
    if (pinned_) (void)::sched_setaffinity(0, sizeof saved_, &saved_);
  }
  ThreadPinning(const ThreadPinning&) = delete;
  ThreadPinning& operator=(const ThreadPinning&) = delete;
  int sky_cpu() const { return sky_cpu_; }

 private:
  cpu_set_t saved_{};
  int sky_cpu_ = -1;
  bool pinned_ = false;
};

class SessionLoop {
 public:
  SessionLoop(const SessionLoopOptions& options, SessionFeed& feed);
  SessionLoop(const SessionLoop&) = delete;
  SessionLoop& operator=(const SessionLoop&) = delete;
  ~SessionLoop();
  SessionResult run();

 private:
  void open_outputs();
  void open_hmd_half();
  // Brackets: consecutive frames with one bracket_id, processed here (sky thread off) or
  // handed to the sky thread.
  void flush_bracket();
  void process_bracket(std::vector<capture::Frame> frames);
  runtime::SkyBracket assemble_bracket(const std::vector<capture::Frame>& frames);
  void start_engine(capture::PixelFormat format);
  // The engine's state as the HMD half's snapshot: planes copied (copy, for another thread) or
  // borrowed (the loop's own thread), shared with `previous` where unchanged.
  std::shared_ptr<const SkySnapshot> snapshot_of_engine(const std::shared_ptr<const SkySnapshot>& previous, bool copy) const;
  // The sky thread: brackets in order from jobs_, each published when processed.
  void sky_thread_main();
  void stop_sky_thread();
  // The sky an HMD frame is composited on (docs/SESSION.md "Threads").
  std::shared_ptr<const SkySnapshot> sky_for_frame(double& ms_waited);
  void compare_with_truth(std::uint64_t bracket_id, const runtime::SessionFrame& f, ordered_json& j);
  void bracket_progress(const runtime::SessionFrame& f) const;
  // One HMD frame: pose from tags -> planes in view (refresh stale ones) -> shading when the sky
  // changed -> composite. The frame's work counts the sky work done since the previous frame.
  void hmd_step(const capture::Frame& frame);
  runtime::HmdPose hmd_pose(const capture::Frame& frame, const runtime::RgbImage& rgb);
  void compare_pose_with_truth(const capture::Frame& frame, const runtime::HmdPose& pose, ordered_json& j);
  runtime::RgbImage shade_and_composite(const capture::Frame& frame, const runtime::RgbImage& rgb,
                                        const runtime::HmdPose& pose, std::shared_ptr<const SkySnapshot> sky,
                                        HmdFrameRecord& rec, ordered_json& j);
  // After the last frame.
  std::vector<std::string> write_sky_outputs() const;
  void write_report(const SourceSummary& rr, const HmdStats& h) const;
  SessionResult result(SourceSummary rr, HmdStats h, std::vector<std::string> written) const;
  std::string failure_message() const;

  const SessionLoopOptions& o_;
  SessionFeed& feed_;
  const std::filesystem::path out_;
  const std::chrono::steady_clock::time_point t_total_;
  const calib::CameraModel model_;
  // The sky camera's orientation (from `skyshade register`); default: looking straight up.
  const Eigen::Matrix3d R_enu_cam_;
  luminance::RadiometricModel radiometry_;
  const runtime::BasisStore basis_;
  const bool hmd_half_;
  const std::size_t bracket_size_;
  runtime::SessionOptions so_;
  const bool no_skip_;  // the naive loop: every bracket recombined, every plane
  const std::map<std::uint64_t, TruthLine> truth_;
  std::ofstream frames_out_;

  // The HMD half: scene, site survey, lens, compositor.
  std::optional<runtime::HmdView> view_;
  std::optional<runtime::Scene> scene_;
  std::map<std::uint64_t, HmdTruth> hmd_truth_, pose_stream_;
  std::ofstream hmd_out_;
  std::filesystem::path frames_dir_;
  bool write_frames_ = true;
  double budget_ms_ = 33;
  std::vector<HmdFrameRecord> hmd_frames_;
  std::uint64_t hmd_pose_lost_ = 0, hmd_no_sky_ = 0, hmd_refused_ = 0, hmd_planes_skipped_ = 0, hmd_planes_total_ = 0;
  std::uint64_t hmd_shaded_ = 0;
  double pending_ms_sky_ = 0, pending_ms_recombine_ = 0;  // sky work since the last HMD frame
  double worst_pose_m_ = 0, worst_pose_deg_ = 0;
  std::optional<Eigen::Isometry3d> last_pose_;
  std::int64_t last_sky_wall_ns_ = 0;  // the last bracket measured (held skies keep the older one); the sky half's
  std::uint64_t hmd_sky_stale_ = 0;
  std::uint64_t shaded_sky_version_ = 0;
  std::vector<std::uint64_t> uploaded_version_;

  std::optional<runtime::SessionEngine> engine_;
  std::vector<runtime::SessionFrame> frames_;
  std::vector<Eigen::Vector3d> sun_track_;
  double worst_S_rms_ = 0;
  std::size_t compared_ = 0, expected_size_ = 0;
  std::vector<capture::Frame> pending_;

  // Between the halves: with the sky thread, published snapshots; without it, the one snapshot
  // of the engine the loop's thread keeps current.
  SkyPublisher publisher_;
  std::shared_ptr<const SkySnapshot> current_;
  std::uint64_t submitted_ = 0;  // brackets flushed (the version the next HMD frame's sky has)
  bool first_sky_waited_ = false;  // latest sky: the one bounded wait for the first sky was taken
  std::mutex jobs_m_;
  std::condition_variable jobs_cv_;
  std::deque<std::vector<capture::Frame>> jobs_;
  bool jobs_done_ = false;
  std::exception_ptr sky_failure_;
  int pinned_sky_cpu_ = -1;  // pin_threads: the sky thread's CPU (-1: not pinned)
  std::thread sky_worker_;  // last: joined (~SessionLoop) before the members it uses go
};

SessionLoop::SessionLoop(const SessionLoopOptions& options, SessionFeed& feed)
    : o_((options.validate(), options)),
      feed_(feed),
      out_(options.out_dir),
      t_total_(std::chrono::steady_clock::now()),
      model_(calib::CameraModel::load(options.sky_model)),
      R_enu_cam_(options.R_enu_cam),
      radiometry_(luminance::RadiometricModel::load(options.radiometry)),
      basis_(runtime::BasisStore::open(options.basis)),
      hmd_half_(feed.hmd_half),
      bracket_size_(feed.bracket_size),
      so_(engine_options(options)),
      no_skip_(options.no_skip),
      truth_(read_truth(options.truth)) {
  open_outputs();
}

void SessionLoop::open_outputs() {
  std::error_code ec;
  std::filesystem::create_directories(out_, ec);
  if (ec) throw IoError("cannot create '" + out_.string() + "': " + ec.message());
  frames_out_.open(out_ / "frames.jsonl");
  if (!frames_out_) throw IoError("cannot write '" + (out_ / "frames.jsonl").string() + "'");
  frames_dir_ = out_ / "frames";
  write_frames_ = o_.write_frames;
  budget_ms_ = o_.budget_ms;
  if (hmd_half_) open_hmd_half();
}

void SessionLoop::open_hmd_half() {
  if (o_.site.empty() || o_.scene.empty())
    throw InvalidArgument("the HMD half needs a scene and a site file (the surveyed tags)");
  const calib::SiteFile site = calib::load_site_file(o_.site);
  const std::string hmd_model_path = o_.hmd_model.empty() ? site.hmd_camera_model : o_.hmd_model;
  if (hmd_model_path.empty()) throw InvalidArgument(o_.site + ": the site file names no HMD camera model; give --hmd-model");
  const calib::CameraModel hmd_model = calib::CameraModel::load(hmd_model_path);
  scene_.emplace(runtime::read_scene(o_.scene));
  std::vector<runtime::ShadowPlane> planes;
  for (std::size_t j = 0; j < basis_.planes(); ++j) planes.push_back(basis_.plane(j).plane);
  runtime::HmdViewOptions vo;
  vo.albedo = o_.albedo;
  vo.compositor.supersample = o_.supersample;
  view_.emplace(hmd_model, *scene_, planes, calib::surveyed_corners(site), vo);
  hmd_truth_ = read_hmd_truth(o_.hmd_truth);
  if (!o_.poses.empty()) {
    // An external pose stream (tracker, motion capture): T_enu_hmd per HMD frame sequence.
    if (!std::filesystem::exists(o_.poses)) throw IoError("cannot open pose stream '" + o_.poses + "'");
    pose_stream_ = read_hmd_truth(o_.poses);
    if (pose_stream_.empty()) throw InvalidArgument("pose stream '" + o_.poses + "' holds no poses");
  }
  hmd_out_.open(out_ / "hmd.jsonl");
  if (!hmd_out_) throw IoError("cannot write '" + (out_ / "hmd.jsonl").string() + "'");
  if (write_frames_) {
    std::error_code ec;
    std::filesystem::create_directories(frames_dir_, ec);
    if (ec) throw IoError("cannot create '" + frames_dir_.string() + "': " + ec.message());
  }
}

// The pending frames as one bracket, with what is wrong with it said in its problem.
runtime::SkyBracket SessionLoop::assemble_bracket(const std::vector<capture::Frame>& pending) {
  runtime::SkyBracket b;
  b.t_ns = pending.front().t.wall_ns;
  expected_size_ = std::max(expected_size_, pending.size());
  for (std::size_t i = 0; i < pending.size(); ++i) {
    const capture::Frame& f = pending[i];
    if (f.status != capture::FrameStatus::Good) {
      b.complete = false;
      b.problem += "frame " + std::to_string(f.sequence) + " " + capture::to_string(f.status) + "; ";
      continue;
    }
    if (f.bracket_index != static_cast<int>(i)) {
      b.complete = false;
      b.problem += "exposure " + std::to_string(i) + " missing; ";
    }
    try {
      b.frames.push_back(bracket_frame_of(f));
    } catch (const Error& e) {
      b.complete = false;
      b.problem += std::string(e.what()) + "; ";
    }
  }
  if (pending.size() < expected_size_) {
    b.complete = false;
    b.problem += std::to_string(expected_size_ - pending.size()) + " exposure(s) missing; ";
  }
  return b;
}

// The engine, on the first bracket: its pixel format says the CFA.
void SessionLoop::start_engine(capture::PixelFormat format) {
  const std::string cfa = cfa_of(format);
  if (cfa != "none") {
    radiometry_.cfa = cfa;
    so_.sky_table.cfa = luminance::cfa_from_string(cfa);
  } else {
    so_.sky_table.cfa = luminance::cfa_from_string(radiometry_.cfa);
  }
  if (so_.sky_table.stride_px < 0) so_.sky_table.stride_px = luminance::auto_stride_px(model_, so_.sky_table.cfa);
  if (o_.progress) std::fprintf(stderr, "%s: building the sky table (%s) ...\n", feed_.command.c_str(), basis_.dome_spec().c_str());
  engine_.emplace(model_, R_enu_cam_, radiometry_, basis_, so_);
}

void SessionLoop::compare_with_truth(std::uint64_t bracket_id, const runtime::SessionFrame& f, ordered_json& j) {
  const auto t = truth_.find(bracket_id);
  if (t == truth_.end() || !(f.state == runtime::SkyState::Measured || f.state == runtime::SkyState::Unchanged)) return;
  const luminance::SkyMeasurement& m = engine_->measurement();
  const luminance::Dome& dome = engine_->table().dome();
  double sum = 0;
  int n = 0;
  for (std::size_t i = 0; i < dome.size() && i < t->second.S.size(); ++i) {
    if (dome.cell(i).dir_enu.z() < std::sin(5 * M_PI / 180) || !(t->second.S[i] > 0)) continue;
    const double rel = m.S[i] / t->second.S[i] - 1;
    sum += rel * rel, ++n;
  }
  ordered_json e;
  e["S_rms"] = n ? std::sqrt(sum / n) : 0.0;
  worst_S_rms_ = std::max(worst_S_rms_, e["S_rms"].get<double>());
  ++compared_;
  if (m.sun.visible && t->second.sun_visible) {
    e["sun_direction_deg"] = std::acos(std::clamp(m.sun.dir_enu.dot(t->second.sun_dir), -1.0, 1.0)) * 180 / M_PI;
    e["sun_illuminance"] = m.sun.illuminance_lux / t->second.sun_lux - 1;
  }
  e["sun_found"] = m.sun.visible;
  e["sun_expected"] = t->second.sun_visible;
  j["errors_vs_truth"] = e;
}

void SessionLoop::bracket_progress(const runtime::SessionFrame& f) const {
  if (!o_.progress) return;
  // Why a bracket gave no new sky, on its own line whenever the state changes to it: the
  // progress line alone would only say "none" or "held" over and over.
  const bool fresh = f.state == runtime::SkyState::Measured || f.state == runtime::SkyState::Unchanged;
  if (!fresh && !f.note.empty() && (frames_.empty() || frames_.back().state != f.state))
    progress_line(true, "%s: bracket %zu %s: %s", feed_.command.c_str(), frames_.size() + 1, runtime::to_string(f.state),
                  f.note.c_str());
  progress_line(false, "%s: bracket %zu %-9s %6.1f ms", feed_.command.c_str(), frames_.size() + 1, runtime::to_string(f.state),
                f.ms_sky + f.ms_recombine);
}

void SessionLoop::flush_bracket() {
  if (pending_.empty()) return;
  ++submitted_;
  if (!o_.sky_thread) {
    process_bracket(std::move(pending_));
  } else {
    {
      std::lock_guard lock(jobs_m_);
      jobs_.push_back(std::move(pending_));
    }
    jobs_cv_.notify_one();
  }
  pending_.clear();
}

// One bracket: the engine, its record, the snapshot the HMD half will composite on.
void SessionLoop::process_bracket(std::vector<capture::Frame> pending) {
  const runtime::SkyBracket b = assemble_bracket(pending);
  const std::uint64_t id = pending.front().bracket_id;
  if (!engine_) start_engine(pending.front().format);
  runtime::SessionFrame f = engine_->process(b);
  if (f.state == runtime::SkyState::Measured || f.state == runtime::SkyState::Unchanged) last_sky_wall_ns_ = b.t_ns;
  if (!o_.sky_thread) {  // on the HMD path: counted on the next HMD frame
    pending_ms_sky_ += f.ms_sky;
    pending_ms_recombine_ += f.ms_recombine;
  }
  ordered_json j;
  j["bracket_id"] = id;
  j["wall_ns"] = f.t_ns;
  j["state"] = runtime::to_string(f.state);
  j["note"] = f.note;
  j["sun"] = {{"visible", f.sun_visible}, {"dir_enu", vec3(f.sun_dir_enu)}, {"illuminance", f.sun_illuminance_lux}};
  j["horizontal_illuminance_lux"] = f.horizontal_illuminance_lux;
  j["change"] = {{"S_relative", f.sky_change_relative}, {"sun_relative", f.sun_change_relative}, {"sun_deg", f.sun_change_deg}};
  j["ms"] = {{"sky", f.ms_sky}, {"recombine", f.ms_recombine}};
  j["skipped"] = {{"cells_negligible", f.recombine.cells_skipped_negligible},
                  {"cells_below_horizon", f.recombine.cells_below_horizon},
                  {"tiles_empty", f.recombine.tiles_empty},
                  {"tiles_empty_kept", f.recombine.tiles_empty_kept},
                  {"planes_out_of_view", f.recombine.planes_skipped_view}};
  compare_with_truth(id, f, j);
  frames_out_ << json_text(j) << "\n";
  frames_out_.flush();
  if (f.sun_visible) sun_track_.push_back(f.sun_dir_enu);
  bracket_progress(f);
  frames_.push_back(std::move(f));
  if (!hmd_half_) return;
  if (o_.sky_thread) publisher_.publish(snapshot_of_engine(publisher_.latest(), true));
  else current_ = snapshot_of_engine(current_, false);
}

std::shared_ptr<const SkySnapshot> SessionLoop::snapshot_of_engine(const std::shared_ptr<const SkySnapshot>& previous,
                                                                   bool copy) const {
  auto s = std::make_shared<SkySnapshot>();
  s->version = frames_.size();
  s->last_sky_wall_ns = last_sky_wall_ns_;
  s->has_alpha = engine_->has_alpha();
  s->sky_version = engine_->sky_version();
  if (!s->has_alpha) return s;
  const std::vector<runtime::PlaneImage>& alpha = engine_->alpha();
  for (std::size_t p = 0; p < alpha.size(); ++p) {
    s->plane_version.push_back(engine_->plane_version(p));
    if (previous && p < previous->alpha.size() && previous->plane_version[p] == s->plane_version[p])
      s->alpha.push_back(previous->alpha[p]);
    else if (copy)
      s->alpha.push_back(std::make_shared<const runtime::PlaneImage>(alpha[p]));
    else  // borrowed: valid while the engine is untouched, i.e. within this thread's frame
      s->alpha.push_back(std::shared_ptr<const runtime::PlaneImage>(std::shared_ptr<void>(), &alpha[p]));
  }
  if (previous && previous->lighting && previous->sky_version == s->sky_version) {
    s->lighting = previous->lighting;
    s->white_lux = previous->white_lux;
  } else {
    // Lit by the sky the shadows were made from (luminance's value: SH9, the sun, cells).
    const luminance::Sky& sky = engine_->measured_sky();
    s->lighting = std::make_shared<const runtime::SkyLighting>(runtime::SkyLighting::from(sky));
    s->white_lux = sky.horizontal_illuminance_lux.value_or(0);
  }
  return s;
}

void SessionLoop::sky_thread_main() {
  if (pinned_sky_cpu_ >= 0) {  // --pin-threads: the CPU the HMD thread left free (its workers inherit it)
    cpu_set_t one;
    CPU_ZERO(&one);
    CPU_SET(pinned_sky_cpu_, &one);
    (void)::sched_setaffinity(0, sizeof one, &one);
  }
  // Below the HMD thread on a shared core (docs/SESSION.md "Threads"): sky_nice above the
  // process's own nice (a session started under `nice -n 10` keeps its order). Nice applies per
  // thread on Linux, and the engine's worker threads, started from here, inherit it. A refusal
  // leaves the thread as it was (a priority is a preference, not a requirement).
  if (o_.sky_nice > 0) {
    const id_t tid = static_cast<id_t>(::syscall(SYS_gettid));
    errno = 0;
    const int base = ::getpriority(PRIO_PROCESS, tid);
    if (errno == 0) (void)::setpriority(PRIO_PROCESS, tid, std::min(19, base + o_.sky_nice));
  }
  try {
    while (true) {
      std::vector<capture::Frame> job;
      {
        std::unique_lock lock(jobs_m_);
        jobs_cv_.wait(lock, [&] { return !jobs_.empty() || jobs_done_; });
        if (jobs_.empty()) return;
        job = std::move(jobs_.front());
        jobs_.pop_front();
      }
      process_bracket(std::move(job));
    }
  } catch (...) {
    sky_failure_ = std::current_exception();
    publisher_.fail(sky_failure_);
  }
}

void SessionLoop::stop_sky_thread() {
  if (!sky_worker_.joinable()) return;
  {
    std::lock_guard lock(jobs_m_);
    jobs_done_ = true;
  }
  jobs_cv_.notify_one();
  sky_worker_.join();
}

SessionLoop::~SessionLoop() { stop_sky_thread(); }

// Off: the engine's state now. On, deterministic: the sky of every bracket fed before this
// frame, waited for if still in work (the frame then shows what the loop without the thread
// shows). On, live: whatever the sky thread has published, never waited for: before the first
// sky (the sky table's build and the first bracket, seconds) frames pass through as no_sky.
std::shared_ptr<const SkySnapshot> SessionLoop::sky_for_frame(double& ms_waited) {
  ms_waited = 0;
  if (!o_.sky_thread) return current_;
  const auto t0 = std::chrono::steady_clock::now();
  if (!o_.deterministic) {
    std::shared_ptr<const SkySnapshot> s = publisher_.latest_or_failure();
    if (s || submitted_ == 0 || first_sky_waited_ || o_.first_sky_wait_s <= 0) return s;
    // A bounded wait, once (first_sky_wait_s: tests, fast replays), counted as a wait.
    first_sky_waited_ = true;
    s = publisher_.wait_for(1, o_.first_sky_wait_s);
    ms_waited = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    return s;
  }
  std::shared_ptr<const SkySnapshot> s = publisher_.wait_for(submitted_);
  // The first sky's wait is mostly the sky table's build (the engine's set-up, seconds), which
  // the loop without the thread does outside every frame's record too: not counted as a wait.
  if (submitted_ > 1) ms_waited = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (s && s->version != submitted_)
    throw Error("session: the sky thread published version " + std::to_string(s->version) + " for frame expecting " +
                std::to_string(submitted_));
  return s;
}

// The frame's pose: from its tags, or from the pose stream when one was given.
runtime::HmdPose SessionLoop::hmd_pose(const capture::Frame& frame, const runtime::RgbImage& rgb) {
  runtime::HmdPose pose;
  if (pose_stream_.empty()) {
    // The frame's capture time: a dropped or late frame scales the velocity prediction's step.
    pose = o_.pose_tracking ? view_->track(rgb, frame.t.wall_ns) : view_->locate(rgb, last_pose_);
  } else if (const auto ps = pose_stream_.find(frame.sequence); ps != pose_stream_.end()) {
    pose.result.status = calib::RegistrationStatus::kOk;
    pose.result.T_enu_hmd = ps->second.T_enu_hmd;
    pose.result.rms_px = 0;
    pose.result.message = "from the pose stream";
  } else {
    pose.result.status = calib::RegistrationStatus::kTooFewInputs;
    pose.result.message = "no pose in the stream for this frame";
  }
  return pose;
}

void SessionLoop::compare_pose_with_truth(const capture::Frame& frame, const runtime::HmdPose& pose, ordered_json& j) {
  const auto t = hmd_truth_.find(frame.sequence);
  if (t == hmd_truth_.end()) return;
  const double dp = (pose.result.T_enu_hmd.translation() - t->second.T_enu_hmd.translation()).norm();
  const double dr = Eigen::AngleAxisd(pose.result.T_enu_hmd.rotation().transpose() * t->second.T_enu_hmd.rotation()).angle() * 180 / M_PI;
  worst_pose_m_ = std::max(worst_pose_m_, dp), worst_pose_deg_ = std::max(worst_pose_deg_, dr);
  j["pose_error_vs_truth"] = {{"position_m", dp}, {"rotation_deg", dr}};
}

// A located frame on a sky: planes in view (refresh stale ones), shading when the sky changed,
// the composite.
runtime::RgbImage SessionLoop::shade_and_composite(const capture::Frame& frame, const runtime::RgbImage& rgb,
                                                   const runtime::HmdPose& pose, std::shared_ptr<const SkySnapshot> sky,
                                                   HmdFrameRecord& rec, ordered_json& j) {
  // The sky's age at this frame: a lost sky camera leaves the last sky in use, flagged.
  const double sky_age_s = static_cast<double>(frame.t.wall_ns - sky->last_sky_wall_ns) * 1e-9;
  j["sky_age_s"] = sky_age_s;
  if (sky_age_s > so_.max_sky_age_s) {
    j["sky_stale"] = true;
    ++hmd_sky_stale_;
  }
  std::vector<bool> visible = view_->planes_in_view(pose.result.T_enu_hmd);
  if (no_skip_) visible.assign(visible.size(), true);
  std::size_t shown = 0;
  for (bool v : visible) shown += v ? 1 : 0;
  hmd_planes_total_ += visible.size();
  hmd_planes_skipped_ += visible.size() - shown;
  if (!o_.sky_thread) {
    // Today's loop: the engine recombines only the planes in view, so a plane coming into view
    // is recombined here, on the HMD path. (The sky thread recombines every plane.)
    engine_->set_plane_visible(visible);
    const double ms = engine_->refresh_planes(visible);
    rec.ms_recombine += ms;
    if (ms > 0) current_ = snapshot_of_engine(current_, false);
    sky = current_;
  }
  if (sky->sky_version != shaded_sky_version_ || no_skip_) {
    rec.ms_shade = view_->set_light(*sky->lighting, sky->white_lux);
    shaded_sky_version_ = sky->sky_version;
    ++hmd_shaded_;
  }
  uploaded_version_.resize(sky->alpha.size(), 0);
  const auto t_comp = std::chrono::steady_clock::now();
  for (std::size_t p = 0; p < sky->alpha.size(); ++p)
    if (sky->plane_version[p] != uploaded_version_[p] || no_skip_) {
      view_->set_plane_alpha(p, *sky->alpha[p]);
      uploaded_version_[p] = sky->plane_version[p];
    }
  runtime::CompositorTimings ct;
  runtime::RgbImage composite = view_->render(rgb, pose.result.T_enu_hmd, &ct);
  rec.ms_composite = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_comp).count();
  rec.composited = true;
  j["composite_ms"] = {{"upload", ct.ms_upload}, {"draw", ct.ms_draw}, {"warp", ct.ms_warp}, {"readback", ct.ms_readback}};
  ordered_json planes = ordered_json::array();
  for (std::size_t p = 0; p < visible.size(); ++p) planes.push_back(visible[p]);
  j["planes_in_view"] = planes;
  return composite;
}

void SessionLoop::hmd_step(const capture::Frame& frame) {
  const auto t_step = std::chrono::steady_clock::now();
  HmdFrameRecord rec;
  rec.sequence = frame.sequence;
  ordered_json j;
  j["sequence"] = frame.sequence;
  j["wall_ns"] = frame.t.wall_ns;
  std::string note;
  std::optional<runtime::RgbImage> rgb;
  if (frame.status != capture::FrameStatus::Good) {
    note = std::string("frame ") + capture::to_string(frame.status);
  } else {
    try {
      rgb = rgb_of(frame, view_->camera().width_px(), view_->camera().height_px());
    } catch (const Error& e) {
      note = e.what();
    }
  }
  rec.ms_decode = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_step).count();
  if (!rgb) {
    ++hmd_refused_;
    rec.state = "refused";
    j["state"] = "refused";
    j["note"] = note;
    hmd_out_ << json_text(j) << "\n";
    hmd_out_.flush();
    hmd_frames_.push_back(rec);
    return;
  }
  const auto t_locate = std::chrono::steady_clock::now();
  const runtime::HmdPose pose = hmd_pose(frame, *rgb);
  rec.ms_locate = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_locate).count();
  rec.pose_ok = pose.ok();
  j["pose"] = {{"status", std::string(calib::to_string(pose.result.status))}, {"message", pose.result.message},
               {"tags", pose.tags_surveyed}, {"corners_used", pose.result.used},
               {"rms_px", pose.ok() ? ordered_json(pose.result.rms_px) : ordered_json(nullptr)},
               {"ms_detect", pose.ms_detect}, {"ms_pose", pose.ms_pose}};
  if (pose_stream_.empty()) j["pose"]["source"] = runtime::to_string(pose.source);  // tracked, full-frame, lost
  if (!pose.fallback.empty()) j["pose"]["fallback"] = pose.fallback;
  if (pose.band >= 0) j["pose"]["band"] = pose.band;
  runtime::RgbImage composite = *rgb;
  std::string state;
  if (!pose.ok()) {
    ++hmd_pose_lost_;
    last_pose_.reset();
    state = "pose_lost";  // the frame passes through unaltered: no pose, no overlay
  } else {
    last_pose_ = pose.result.T_enu_hmd;
    rec.pose_rms_px = pose.result.rms_px;
    compare_pose_with_truth(frame, pose, j);
    double ms_wait = 0;
    std::shared_ptr<const SkySnapshot> sky = sky_for_frame(ms_wait);
    rec.ms_sky_wait = ms_wait;
    if (!sky || !sky->has_alpha) {
      ++hmd_no_sky_;
      state = "no_sky";
    } else {
      composite = shade_and_composite(frame, *rgb, pose, std::move(sky), rec, j);
      state = "composited";
    }
  }
  if (feed_.live) {
    // Capture to composite: the frame's host clock stamp to now (both CLOCK_MONOTONIC).
    const double latency_ms = static_cast<double>(capture::monotonic_now_ns() - frame.t.host_monotonic_ns) * 1e-6;
    j["latency_ms"] = latency_ms;
    rec.latency_ms = latency_ms;
  }
  rec.ms_sky = pending_ms_sky_;
  rec.ms_recombine += pending_ms_recombine_;
  pending_ms_sky_ = pending_ms_recombine_ = 0;
  j["state"] = state;
  j["ms"] = {{"sky", rec.ms_sky}, {"recombine", rec.ms_recombine}, {"shade", rec.ms_shade},
             {"composite", rec.ms_composite}, {"work", rec.ms_sky + rec.ms_recombine + rec.ms_shade + rec.ms_composite},
             {"locate", rec.ms_locate}, {"decode", rec.ms_decode}};
  if (o_.sky_thread) j["ms"]["sky_wait"] = rec.ms_sky_wait;
  if (write_frames_) {
    char name[64];
    std::snprintf(name, sizeof name, "%06llu.png", static_cast<unsigned long long>(frame.sequence));
    write_png((frames_dir_ / name).string(), composite);
    j["out"] = std::string("frames/") + name;
  }
  // The whole step, decode to the records written (the frame's PNG included): what the loop
  // spends per frame, so 1000 / step_ms is the rate it can keep up with.
  j["ms"]["step"] = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_step).count();
  hmd_out_ << json_text(j) << "\n";
  hmd_out_.flush();
  rec.state = state;
  if (o_.hash_frames) rec.frame_hash = fnv1a(composite.rgb.data(), composite.rgb.size());
  if (o_.progress)
    progress_line(false, "%s: HMD frame %zu %-10s work %5.1f ms", feed_.command.c_str(), hmd_frames_.size() + 1, state.c_str(),
                  rec.ms_sky + rec.ms_recombine + rec.ms_shade + rec.ms_composite);
  hmd_frames_.push_back(rec);
}

// The last good sky's planes, its dome plot with the sun's track, the timing chart. Returns the
// planes' paths.
std::vector<std::string> SessionLoop::write_sky_outputs() const {
  std::vector<std::string> written;
  if (engine_->has_alpha())
    for (std::size_t j = 0; j < engine_->alpha().size(); ++j) {
      const std::string path = (out_ / (basis_.plane(j).plane.name + ".exr")).string();
      write_alpha_exr(path, engine_->alpha()[j]);
      written.push_back(path);
    }
  const luminance::Dome& dome = engine_->table().dome();
  DomePlot plot;
  const bool any_sky = engine_->summary().measured > 0;  // else the measurement is empty
  plot.title = any_sky ? "S_i of the last measured sky, " + dome.spec() + "; the sun's measured track"
                       : "No sky was measured in this session; " + dome.spec() + ", cells by solid angle";
  plot.track_enu = sun_track_;
  plot.values = any_sky ? &engine_->measurement().S : nullptr;
  plot.value_unit = "lux";
  if (!sun_track_.empty()) plot.marker_enu = sun_track_.back();
  write_dome_svg(dome, (out_ / "sky.svg").string(), plot);
  write_timing_svg((out_ / "timing.svg").string(), frames_);
  return written;
}

// report.md (and, with the HMD half, its two plots).
void SessionLoop::write_report(const SourceSummary& rr, const HmdStats& h) const {
  const runtime::SessionSummary& s = engine_->summary();
  std::ostringstream md;
  md << "# " << feed_.title << "\n\n"
     << "| brackets | measured | unchanged (recombination skipped) | held | stale | none | refused | time went back |\n"
     << "| --- | --- | --- | --- | --- | --- | --- | --- |\n"
     << "| " << s.brackets << " | " << s.measured << " | " << s.unchanged << " | " << s.held << " | " << s.stale << " | "
     << s.none << " | " << s.refused << " | " << s.time_went_backwards << " |\n\n"
     << rr.line << "\n\n"
     << "Time: S_i + sun " << s.ms_sky_total << " ms, recombination " << s.ms_recombine_total << " ms in all.\n\n";
  if (compared_) md << "Against the recording's truth: worst S_i RMS over " << compared_ << " brackets " << 100 * worst_S_rms_ << " %.\n\n";
  md << "![per-bracket time](timing.svg)\n\n![S_i of the last sky, the sun's track](sky.svg)\n\n";
  // The HMD half: what each frame cost, what it skipped, how well its pose was found.
  if (hmd_half_) {
    write_hmd_timing_svg((out_ / "hmd_timing.svg").string(), hmd_frames_, budget_ms_);
    write_pose_svg((out_ / "hmd_pose.svg").string(), hmd_frames_);
    char row[512];
    md << "## HMD frames\n\n"
       << "| frames | composited | pose lost (no surveyed tag) | before the first sky | refused | planes skipped (out of view) | model re-shaded | on a stale sky |\n"
       << "| --- | --- | --- | --- | --- | --- | --- | --- |\n"
       << "| " << hmd_frames_.size() << " | " << h.composited << " | " << hmd_pose_lost_ << " | " << hmd_no_sky_ << " | "
       << hmd_refused_ << " | " << hmd_planes_skipped_ << " of " << hmd_planes_total_ << " | " << hmd_shaded_ << " | "
       << hmd_sky_stale_ << " |\n\n"
       << (o_.sky_thread ? "Per composited frame (ms; the sky's work is on its own thread, not the frame's):\n\n"
                         : "Per composited frame (ms; the sky's work counted on the first frame after its bracket):\n\n")
       << "| stage | mean | p95 | max |\n| --- | --- | --- | --- |\n";
    const std::pair<const char*, StageStats> rows[] = {{"S_i + sun", h.sky},     {"recombination", h.recombine},
                                                       {"shading", h.shade},     {"composite", h.composite},
                                                       {"**work**", h.work},     {"pose (tags, not in the work)", h.locate},
                                                       {"latency, capture to composite (live)", h.latency}};
    for (const auto& [name, v] : rows) {
      if (&v == &rows[6].second && !feed_.live) continue;  // latency: only from live cameras
      std::snprintf(row, sizeof row, "| %s | %.2f | %.2f | %.2f |\n", name, v.mean, v.p95, v.max);
      md << row;
    }
    if (o_.sky_thread) {
      std::snprintf(row, sizeof row, "| waited for the sky (deterministic replay; not in the work) | %.2f | %.2f | %.2f |\n",
                    h.sky_wait.mean, h.sky_wait.p95, h.sky_wait.max);
      md << row;
    }
    if (feed_.live) {
      const LatencyStats& l = h.latency_shown;
      std::snprintf(row, sizeof row,
                    "\nLatency, capture to shown, over every frame shown (composited or passed through; frames "
                    "dropped: %llu):\n\n| frames | mean ms | p50 | p95 | p99 | max | over 33 ms | over 50 ms |\n"
                    "| --- | --- | --- | --- | --- | --- | --- | --- |\n| %llu | %.1f | %.1f | %.1f | %.1f | %.1f | %llu | %llu |\n",
                    static_cast<unsigned long long>(rr.dropped), static_cast<unsigned long long>(l.frames), l.mean, l.p50,
                    l.p95, l.p99, l.max, static_cast<unsigned long long>(l.over_33_ms),
                    static_cast<unsigned long long>(l.over_50_ms));
      md << row;
    }
    md << "\nBudget " << budget_ms_ << " ms per frame.";
    md << (o_.sky_thread ? (o_.deterministic ? " The sky on its own thread; each frame on the sky of the brackets before it."
                                             : " The sky on its own thread; each frame on the latest published sky.")
                         : " The sky on the HMD frames' path (--sky-thread off).");
    if (!hmd_truth_.empty())
      md << " Pose against the recording's truth: worst position " << worst_pose_m_ * 1000 << " mm, worst rotation "
         << worst_pose_deg_ << " deg.";
    md << "\n\n![per HMD frame time](hmd_timing.svg)\n\n![pose residuals](hmd_pose.svg)\n\n";
  }
  md << "## Events\n\n";
  for (const auto& e : rr.events) md << "- " << e << "\n";
  write_bracket_notes(md, frames_);
  std::ofstream r(out_ / "report.md");
  if (!(r << md.str())) throw IoError("cannot write '" + (out_ / "report.md").string() + "'");
}

// What the loop found, for the caller's output (and tests).
SessionResult SessionLoop::result(SourceSummary rr, HmdStats h, std::vector<std::string> written) const {
  SessionResult r;
  r.sky = engine_->summary();
  r.brackets = frames_;
  r.source = std::move(rr);
  r.compared = compared_;
  r.worst_S_rms = worst_S_rms_;
  r.written = std::move(written);
  r.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_total_).count();
  r.hmd_half = hmd_half_;
  r.live = feed_.live;
  r.frames = hmd_frames_;
  r.hmd = h;
  r.pose_lost = hmd_pose_lost_, r.no_sky = hmd_no_sky_, r.refused = hmd_refused_;
  r.planes_skipped = hmd_planes_skipped_, r.planes_total = hmd_planes_total_;
  r.reshaded = hmd_shaded_, r.sky_stale = hmd_sky_stale_;
  r.has_pose_truth = !hmd_truth_.empty();
  r.worst_pose_m = worst_pose_m_, r.worst_pose_deg = worst_pose_deg_;
  if (view_) r.renderer = view_->gl_renderer();
  r.failure = failure_message();
  return r;
}

// Brackets came, but none gave a sky: the session failed, though its report says why.
std::string SessionLoop::failure_message() const {
  const runtime::SessionSummary& s = engine_->summary();
  if (s.measured > 0) return "";
  std::string last_note;
  for (auto f = frames_.rbegin(); f != frames_.rend() && last_note.empty(); ++f) last_note = f->note;
  char text[256];
  std::snprintf(text, sizeof text, "no bracket gave a sky (%llu brackets, %llu none, %llu refused); the last one's note: ",
                static_cast<unsigned long long>(s.brackets), static_cast<unsigned long long>(s.none),
                static_cast<unsigned long long>(s.refused));
  return feed_.title + ": " + text + (last_note.empty() ? "(none)" : last_note);
}

SessionResult SessionLoop::run() {
  const ThreadPinning pinning(o_.pin_threads && o_.sky_thread);
  pinned_sky_cpu_ = pinning.sky_cpu();
  if (o_.sky_thread) sky_worker_ = std::thread([this] { sky_thread_main(); });
  while (true) {
    std::optional<FeedFrame> f = feed_.next();
    if (!f) break;
    if (f->hmd) {
      if (!hmd_half_) continue;
      // A bracket whose exposures are all in is complete: measure it before this view.
      if (!pending_.empty() && bracket_size_ > 0 && pending_.size() >= bracket_size_) flush_bracket();
      hmd_step(f->frame);
      continue;
    }
    if (f->frame.bracket_index < 0) continue;  // not part of a bracket: not sky data for S_i
    if (!pending_.empty() && f->frame.bracket_id != pending_.front().bracket_id) flush_bracket();
    pending_.push_back(std::move(f->frame));
  }
  flush_bracket();
  stop_sky_thread();
  if (sky_failure_) std::rethrow_exception(sky_failure_);
  if (o_.progress) std::fprintf(stderr, "\n");
  if (!engine_) throw InvalidArgument(feed_.title + ": no bracketed sky frames came");

  std::vector<std::string> written = write_sky_outputs();
  SourceSummary rr = feed_.summary();
  const HmdStats h = hmd_stats(hmd_frames_);
  write_report(rr, h);
  return result(std::move(rr), h, std::move(written));
}

}  // namespace

SessionResult run_session_loop(const SessionLoopOptions& options, SessionFeed& feed) {
  return SessionLoop(options, feed).run();
}

}  // namespace skyshade::session
