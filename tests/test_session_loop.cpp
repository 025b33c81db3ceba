// The session library (skyshade/session/loop.hpp) in C++: the demo recording
// (fixtures/demo-session, made by `skyshade session simulate`: 7 sky brackets, 21 HMD frames,
// truth for both) through the loop, its records and files, and the options' refusals.
#include <gtest/gtest.h>

#include <filesystem>
#include <string>
#include <unistd.h>

#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/session/loop.hpp"
#include "skyshade/session/recording_feed.hpp"

namespace skyshade::session {
namespace {

namespace fs = std::filesystem;
const std::string kDemo = std::string(SKYSHADE_FIXTURES_DIR) + "/demo-session";

// The demo's basis, baked once for the whole suite as `skyshade bake --dome geodesic:8
// --samples 4` does (session_demo_test.py's), into a scratch folder.
class SessionLoopTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    scratch_ = new fs::path(fs::temp_directory_path() / ("skyshade-test-session-loop-" + std::to_string(::getpid())));
    fs::create_directories(*scratch_);
    runtime::BakeOptions bo;
    bo.samples_per_cell = 4;
    const runtime::Basis basis = runtime::bake(runtime::read_scene(kDemo + "/scene.json"), luminance::Dome::from_spec("geodesic:8"), bo);
    runtime::write_basis((*scratch_ / "demo.basis").string(), basis, runtime::Quantisation::u8);
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(*scratch_, ec);
    delete scratch_;
  }

  static SessionLoopOptions demo_options(const std::string& out) {
    SessionLoopOptions o;
    o.out_dir = (*scratch_ / out).string();
    const std::string rec = kDemo + "/recording";
    o.sky_model = kDemo + "/sky.cameramodel";
    o.radiometry = rec + "/radiometry.json";
    o.basis = (*scratch_ / "demo.basis").string();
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
};
fs::path* SessionLoopTest::scratch_ = nullptr;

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

}  // namespace
}  // namespace skyshade::session
