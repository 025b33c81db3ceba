// The session library (skyshade/session/loop.hpp) in C++: the demo recording
// (fixtures/demo-session, made by `skyshade session simulate`: 7 sky brackets, 21 HMD frames,
// truth for both) through the loop, its records and files, and the options' refusals; the sky
// thread's determinism (the same frames with it off and on, for 1 and 2 threads, run after
// run) and its publication (a snapshot read while others are published is never mixed).
#include <gtest/gtest.h>
#include <sched.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>
#include <unistd.h>

#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/session/loop.hpp"
#include "skyshade/session/recording_feed.hpp"
#include "skyshade/session/sky_snapshot.hpp"

namespace skyshade::session {
namespace {

namespace fs = std::filesystem;
const std::string kDemo = std::string(SKYSHADE_FIXTURES_DIR) + "/demo-session";

// The demo's basis as `skyshade bake --dome geodesic:8 --samples 4` bakes it: CTest's fixture
// (baked once for every case and session_demo_test.py), or baked here when run by hand.
class SessionLoopTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    scratch_ = new fs::path(fs::temp_directory_path() / ("skyshade-test-session-loop-" + std::to_string(::getpid())));
    fs::create_directories(*scratch_);
    basis_ = new std::string(SKYSHADE_DEMO_BASIS);  // CTest's fixture demo_basis_bake (tests/CMakeLists.txt)
    if (fs::exists(*basis_)) return;
    *basis_ = (*scratch_ / "demo.basis").string();  // run by hand: bake it here
    runtime::BakeOptions bo;
    bo.samples_per_cell = 4;
    const runtime::Basis basis = runtime::bake(runtime::read_scene(kDemo + "/scene.json"), luminance::Dome::from_spec("geodesic:8"), bo);
    runtime::write_basis(*basis_, basis, runtime::Quantisation::u8);
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(*scratch_, ec);
    delete scratch_;
    delete basis_;
  }

  static SessionLoopOptions demo_options(const std::string& out) {
    SessionLoopOptions o;
    o.out_dir = (*scratch_ / out).string();
    const std::string rec = kDemo + "/recording";
    o.sky_model = kDemo + "/sky.cameramodel";
    o.radiometry = rec + "/radiometry.json";
    o.basis = *basis_;
    o.truth = rec + "/truth.jsonl";
    o.scene = kDemo + "/scene.json";
    o.site = kDemo + "/site.json";
    o.hmd_truth = rec + "/hmd_truth.jsonl";
    o.max_sky_age_s = 3600;
    o.progress = false;
    o.write_frames = false;
    o.hash_frames = true;
    return o;
  }

  static SessionResult run_demo(const SessionLoopOptions& o) {
    RecordingFeedOptions fo;
    fo.hmd_half = true;
    RecordingFeed rec(kDemo + "/recording", fo);
    return run_session_loop(o, rec.feed());
  }

  static fs::path* scratch_;
  static std::string* basis_;
};
fs::path* SessionLoopTest::scratch_ = nullptr;
std::string* SessionLoopTest::basis_ = nullptr;

TEST_F(SessionLoopTest, TheDemoSessionComposesEveryFrameOnItsSky) {
  const SessionLoopOptions o = demo_options("demo");
  const SessionResult r = run_demo(o);
  EXPECT_TRUE(r.failure.empty()) << r.failure;
  // The sky half: 7 brackets, the two repeated skies skipped, S_i against the truth.
  EXPECT_EQ(r.sky.brackets, 7u);
  EXPECT_EQ(r.sky.measured, 5u);
  EXPECT_EQ(r.sky.unchanged, 2u);
  EXPECT_EQ(r.sky.held + r.sky.stale + r.sky.none, 0u);
  ASSERT_EQ(r.brackets.size(), 7u);
  EXPECT_EQ(r.compared, 7u);
  EXPECT_LT(r.worst_S_rms, 0.01);
  // The HMD half: 21 frames, every one posed from the tags and composited over a sky.
  ASSERT_EQ(r.frames.size(), 21u);
  EXPECT_EQ(r.hmd.composited, 21u);
  EXPECT_EQ(r.pose_lost + r.no_sky + r.refused, 0u);
  for (const HmdFrameRecord& f : r.frames) {
    EXPECT_EQ(f.state, "composited") << f.sequence;
    EXPECT_TRUE(f.pose_ok) << f.sequence;
    EXPECT_LT(f.pose_rms_px, 1.0) << f.sequence;
    EXPECT_NE(f.frame_hash, 0u);
  }
  EXPECT_TRUE(r.has_pose_truth);
  EXPECT_LT(r.worst_pose_m, 0.05);
  EXPECT_LT(r.worst_pose_deg, 0.4);
  // The files: records, report, plots, the planes' alpha; no frames/ (write_frames off).
  for (const char* f : {"frames.jsonl", "hmd.jsonl", "report.md", "timing.svg", "sky.svg", "hmd_timing.svg", "hmd_pose.svg",
                        "ground.exr", "wall.exr"})
    EXPECT_TRUE(fs::exists(fs::path(o.out_dir) / f)) << f;
  EXPECT_FALSE(fs::exists(fs::path(o.out_dir) / "frames"));
  EXPECT_EQ(r.written.size(), 2u);
}

// The loop's pose from tracked tags (the default) against every frame searched whole: the demo's
// frames all posed either way, within the same error of the truth (the demo's frames are 0.5 s
// apart, so the tracker mostly falls back to full frames here; test_pose_tracker has the 30 fps walks).
TEST_F(SessionLoopTest, TrackedAndFullFramePosesAgreeOnTheDemo) {
  SessionLoopOptions o = demo_options("pose-full");
  o.pose_tracking = false;
  const SessionResult full = run_demo(o);
  o = demo_options("pose-tracked");
  ASSERT_TRUE(o.pose_tracking);
  const SessionResult tracked = run_demo(o);
  ASSERT_EQ(full.frames.size(), 21u);
  ASSERT_EQ(tracked.frames.size(), 21u);
  EXPECT_EQ(full.hmd.composited, 21u);
  EXPECT_EQ(tracked.hmd.composited, 21u);
  EXPECT_LT(tracked.worst_pose_m, 0.0094 + 0.002);  // the loop's bar before tracking: 9.4 mm, 0.064 deg
  EXPECT_LT(tracked.worst_pose_deg, 0.064 + 0.01);
  EXPECT_LT(full.worst_pose_m, 0.0094 + 0.002);
  for (std::size_t i = 0; i < 21; ++i) EXPECT_LT(tracked.frames[i].pose_rms_px, 1.0) << i;
}

TEST_F(SessionLoopTest, TheSkyHalfAloneGivesTheSameSkies) {
  SessionLoopOptions o = demo_options("sky-only");
  RecordingFeed rec(kDemo + "/recording");  // the sky camera only
  const SessionResult r = run_session_loop(o, rec.feed());
  EXPECT_EQ(r.sky.brackets, 7u);
  EXPECT_EQ(r.sky.unchanged, 2u);
  EXPECT_FALSE(r.hmd_half);
  EXPECT_TRUE(r.frames.empty());
}

TEST_F(SessionLoopTest, OptionsAreValidatedInOnePlace) {
  const SessionLoopOptions good = demo_options("bad");
  auto refused = [](SessionLoopOptions o, const char* what) {
    try {
      o.validate();
      ADD_FAILURE() << "accepted: " << what;
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(what), std::string::npos) << e.what();
    }
  };
  SessionLoopOptions o = good;
  o.basis.clear();
  refused(o, "basis");
  o = good, o.budget_ms = 0;
  refused(o, "budget_ms");
  o = good, o.supersample = 9;
  refused(o, "supersample");
  o = good, o.stride_px = 0;
  refused(o, "stride_px");
  o = good, o.threads = -1;
  refused(o, "threads");
  o = good, o.first_sky_wait_s = std::nan("");
  refused(o, "first_sky_wait_s");
  EXPECT_NO_THROW(good.validate());
}

TEST_F(SessionLoopTest, AnHmdCameraTheRecordingLacksIsNamed) {
  RecordingFeedOptions fo;
  fo.hmd_half = true;
  fo.hmd_camera = "cam7";
  try {
    RecordingFeed rec(kDemo + "/recording", fo);
    ADD_FAILURE() << "accepted cam7";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("cam7"), std::string::npos) << e.what();
  }
}


std::vector<std::uint64_t> hashes(const SessionResult& r) {
  std::vector<std::uint64_t> h;
  for (const HmdFrameRecord& f : r.frames) h.push_back(f.frame_hash);
  return h;
}

// Deterministic replay: each frame on the sky of the brackets fed before it, whether the sky
// half runs on the HMD path (off) or on its own thread with 1 or 2 measurement threads: three
// runs, each with its own thread timing, and the composites hash the same.
TEST_F(SessionLoopTest, DeterministicReplayGivesTheSameFramesWithAndWithoutTheSkyThread) {
  SessionLoopOptions o = demo_options("det-off");
  o.sky_thread = false;
  const SessionResult off = run_demo(o);
  o = demo_options("det-on-1");
  o.threads = 1;
  const SessionResult on1 = run_demo(o);
  o = demo_options("det-on-2");
  o.threads = 2;
  const SessionResult on2 = run_demo(o);
  ASSERT_EQ(off.frames.size(), 21u);
  EXPECT_EQ(off.hmd.composited, 21u);
  EXPECT_EQ(hashes(on1), hashes(off));
  EXPECT_EQ(hashes(on2), hashes(off));
  // The sky's work is off the HMD path with the thread: no frame counts it.
  for (const HmdFrameRecord& f : on1.frames) EXPECT_EQ(f.ms_sky + f.ms_recombine, 0) << f.sequence;
  double off_sky = 0;
  for (const HmdFrameRecord& f : off.frames) off_sky += f.ms_sky;
  EXPECT_GT(off_sky, 0);
  // The same brackets and states either way.
  ASSERT_EQ(on1.brackets.size(), off.brackets.size());
  for (std::size_t k = 0; k < off.brackets.size(); ++k) EXPECT_EQ(on1.brackets[k].state, off.brackets[k].state) << k;
}

// --pin-threads (docs/SESSION.md "Priority and pinning"): the HMD thread on one CPU, the sky
// thread on another; the same frames as unpinned, and the caller's own CPUs back afterwards.
TEST_F(SessionLoopTest, PinnedThreadsGiveTheSameFramesAndTheCallersCpusBack) {
  cpu_set_t before;
  ASSERT_EQ(::sched_getaffinity(0, sizeof before, &before), 0);
  SessionLoopOptions o = demo_options("pin-off");
  const SessionResult plain = run_demo(o);
  o = demo_options("pin-on");
  o.pin_threads = true;
  const SessionResult pinned = run_demo(o);
  ASSERT_EQ(pinned.frames.size(), 21u);
  EXPECT_EQ(hashes(pinned), hashes(plain));
  cpu_set_t after;
  ASSERT_EQ(::sched_getaffinity(0, sizeof after, &after), 0);
  EXPECT_TRUE(CPU_EQUAL(&before, &after));
}

// The latest sky (live's way): a frame never waits for the sky, not even the first (the sky
// table's build): the frames before it pass through, counted as no_sky, and every frame after
// the first composited one is composited too (the published sky is whole and stays published).
// With first_sky_wait_s the first posed frame waits for it once (a replay faster than the
// set-up), so frames are composited whatever the machine's speed.
TEST_F(SessionLoopTest, TheLatestSkyModeNeverWaitsAndPassesFramesThroughUntilTheFirstSky) {
  SessionLoopOptions o = demo_options("latest");
  o.deterministic = false;
  const SessionResult r = run_demo(o);
  EXPECT_EQ(r.sky.brackets, 7u);
  ASSERT_EQ(r.frames.size(), 21u);
  EXPECT_EQ(r.hmd.composited + r.no_sky, 21u);
  EXPECT_EQ(r.pose_lost + r.refused, 0u);
  bool composited = false;
  for (const HmdFrameRecord& f : r.frames) {
    EXPECT_EQ(f.ms_sky_wait, 0) << f.sequence;
    if (composited) {
      EXPECT_EQ(f.state, "composited") << f.sequence;  // no_sky only before the first sky
    }
    composited = composited || f.composited;
  }
  SessionLoopOptions w = demo_options("latest-wait");
  w.deterministic = false;
  w.first_sky_wait_s = 600;
  const SessionResult rw = run_demo(w);
  ASSERT_EQ(rw.frames.size(), 21u);
  EXPECT_EQ(rw.hmd.composited, 21u);  // the first frame waited for the first sky: all composited
  EXPECT_EQ(rw.no_sky, 0u);
  // The wait, if the sky was not already published, is the first frame's alone.
  for (std::size_t k = 1; k < rw.frames.size(); ++k) EXPECT_EQ(rw.frames[k].ms_sky_wait, 0) << k;
}

// A snapshot whose every field says its version n: alpha n in each texel of each plane, the
// sun's colour and the white level n.
std::shared_ptr<const SkySnapshot> numbered_snapshot(std::uint64_t n, const std::shared_ptr<const SkySnapshot>& previous) {
  auto s = std::make_shared<SkySnapshot>();
  s->version = n;
  s->has_alpha = true;
  s->sky_version = n;
  for (std::size_t p = 0; p < 2; ++p) {
    if (p == 1 && previous && n % 2 == 1) {  // plane 1 changes every other version: shared, as the loop shares it
      s->alpha.push_back(previous->alpha[1]);
      s->plane_version.push_back(previous->plane_version[1]);
      continue;
    }
    auto im = std::make_shared<runtime::PlaneImage>();
    im->columns = 16, im->rows = 16;
    im->alpha_unorm16.assign(16 * 16 * 3, static_cast<std::uint16_t>(n % 60000));
    s->alpha.push_back(im);
    s->plane_version.push_back(n);
  }
  auto light = std::make_shared<runtime::SkyLighting>();
  light->sun_rgb_lux = Eigen::Vector3d::Constant(static_cast<double>(n));
  s->lighting = light;
  s->white_lux = static_cast<double>(n);
  s->last_sky_wall_ns = static_cast<std::int64_t>(n);
  return s;
}

// One writer publishes as fast as it can while two readers "composite" (read every texel of
// every plane and the lighting) from the snapshot they hold: none ever sees two versions in one
// frame, and the versions a reader sees never go back.
TEST(SkyPublisher, AFrameNeverSeesAMixedSky) {
  SkyPublisher pub;
  constexpr std::uint64_t kVersions = 20000;
  std::atomic<bool> done{false};
  std::atomic<std::uint64_t> mixed{0}, frames{0};
  auto reader = [&] {
    std::uint64_t last = 0;
    while (!done.load()) {
      const std::shared_ptr<const SkySnapshot> s = pub.latest();
      if (!s) continue;
      const std::uint64_t n = s->version;
      bool ok = n >= last && s->white_lux == static_cast<double>(n) && s->lighting->sun_rgb_lux.x() == static_cast<double>(n) &&
                s->last_sky_wall_ns == static_cast<std::int64_t>(n);
      for (std::size_t p = 0; p < s->alpha.size(); ++p) {
        const std::uint16_t want = static_cast<std::uint16_t>(s->plane_version[p] % 60000);
        for (std::uint16_t a : s->alpha[p]->alpha_unorm16) ok = ok && a == want;
        ok = ok && s->plane_version[p] <= n && n - s->plane_version[p] <= 1;
      }
      if (!ok) ++mixed;
      last = n;
      ++frames;
    }
  };
  std::thread r1(reader), r2(reader);
  std::shared_ptr<const SkySnapshot> previous;
  for (std::uint64_t n = 1; n <= kVersions; ++n) {
    auto s = numbered_snapshot(n, previous);
    pub.publish(s);
    previous = s;
  }
  done.store(true);
  r1.join();
  r2.join();
  EXPECT_EQ(mixed.load(), 0u);
  EXPECT_GT(frames.load(), 0u);
  EXPECT_EQ(pub.latest()->version, kVersions);
}

// wait_for: the version asked for exactly when the writer publishes in order, and the writer's
// failure rethrown to a waiter instead of a hang.
TEST(SkyPublisher, WaitForGivesTheVersionAskedForOrTheWritersFailure) {
  SkyPublisher pub;
  EXPECT_EQ(pub.wait_for(0), nullptr);
  std::thread writer([&] {
    std::shared_ptr<const SkySnapshot> previous;
    for (std::uint64_t n = 1; n <= 50; ++n) {
      previous = numbered_snapshot(n, previous);
      pub.publish(previous);
      std::this_thread::yield();
    }
  });
  for (std::uint64_t v = 1; v <= 50; v += 7) EXPECT_GE(pub.wait_for(v)->version, v);
  writer.join();
  EXPECT_EQ(pub.wait_for(50)->version, 50u);
  pub.fail(std::make_exception_ptr(IoError("the sky thread's disk is full")));
  EXPECT_THROW(pub.wait_for(51), IoError);
}

}  // namespace
}  // namespace skyshade::session
