// The bracket controller against a scripted camera whose lag, in-flight queue, read-back and
// failures are known exactly: every accepted frame must carry the exposure its slot asked for.
#include <gtest/gtest.h>

#include <cmath>
#include <deque>
#include <limits>
#include <set>

#include "skyshade/capture/bracket.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/error.hpp"

namespace sc = skyshade::capture;

namespace {

enum class Readback { None, Register, PerFrame };

struct Script {
  int lag = 0;            // a frame is exposed with the register value of `lag` frames earlier
  int queue_depth = 0;    // frames produced (and host-stamped) before next() hands one out
  Readback readback = Readback::Register;
  std::set<std::uint64_t> incomplete;  // frame numbers delivered as Incomplete
  bool applies_exposure = true;        // false: the register never changes
  bool can_set_exposure = true;
  bool starve = false;                 // next() never returns a frame
};

// A free-running camera model: the register R is what set_exposure_s wrote; frame n is exposed
// with the value R had when frame n - lag was produced; produced frames wait in a queue.
class ScriptedSource : public sc::FrameSource {
 public:
  // The camera has been running at the initial exposure for `lag` frames already.
  explicit ScriptedSource(Script s)
      : s_(std::move(s)), history_(static_cast<std::size_t>(s_.lag), register_s_) {}
  sc::SourceInfo info() const override { return {"scripted:0", "test", "scripted", "0", "test"}; }
  void start() override {}
  void stop() override {}
  std::optional<sc::Frame> next(std::chrono::nanoseconds) override {
    if (s_.starve) return std::nullopt;
    while (queue_.size() <= static_cast<std::size_t>(s_.queue_depth)) queue_.push_back(produce());
    sc::Frame f = std::move(queue_.front());
    queue_.pop_front();
    return f;
  }
  bool set_exposure_s(double e) override {
    if (!s_.can_set_exposure) return false;
    if (s_.applies_exposure) register_s_ = e;
    return true;
  }
  bool set_gain_db(double) override { return false; }
  sc::SourceStats stats() const override { return {}; }

  // Truth for frame numbers: the exposure it really had, in microseconds, is its pixel value.
  static double true_exposure_s(const sc::Frame& f) {
    return static_cast<double>(f.data[0] | (f.data[1] << 8)) * 1e-6;
  }
  std::uint64_t produced() const { return n_; }

 protected:
  sc::Frame produce() {
    history_.push_back(register_s_);
    const double exposed = history_[history_.size() - 1 - static_cast<std::size_t>(s_.lag)];
    const std::uint64_t n = n_;
    sc::Frame f;
    f.camera_id = "scripted:0";
    f.sequence = n;
    f.format = sc::PixelFormat::Mono16;
    f.bits_per_sample = 16;
    f.width = 2;
    f.height = 1;
    const auto us = static_cast<std::uint16_t>(std::lround(exposed * 1e6));
    f.data = {static_cast<std::uint8_t>(us & 0xff), static_cast<std::uint8_t>(us >> 8),
              static_cast<std::uint8_t>(us & 0xff), static_cast<std::uint8_t>(us >> 8)};
    f.exposure_readback_s = s_.readback == Readback::None       ? 0
                            : s_.readback == Readback::Register ? register_s_
                                                                : exposed;
    f.t.host_monotonic_ns = sc::monotonic_now_ns();
    f.status = s_.incomplete.count(n) ? sc::FrameStatus::Incomplete : sc::FrameStatus::Good;
    ++n_;
    return f;
  }

  Script s_;
  double register_s_ = 0.001;
  std::vector<double> history_;
  std::deque<sc::Frame> queue_;
  std::uint64_t n_ = 0;
};

// The same camera with a software trigger: one frame per trigger, exposed with the register as
// it is at the trigger (lag counts triggers).
class TriggeredSource : public ScriptedSource, public sc::SoftwareTrigger {
 public:
  using ScriptedSource::ScriptedSource;
  bool set_software_trigger_mode(bool on) override {
    mode_ = on;
    return true;
  }
  bool software_trigger_mode() const override { return mode_; }
  void trigger() override {
    ++triggers_;
    pending_.push_back(produce());
  }
  std::optional<sc::Frame> next(std::chrono::nanoseconds t) override {
    if (!mode_) return ScriptedSource::next(t);
    if (pending_.empty()) return std::nullopt;
    sc::Frame f = std::move(pending_.front());
    pending_.pop_front();
    return f;
  }
  int triggers_ = 0;

 private:
  bool mode_ = false;
  std::deque<sc::Frame> pending_;
};

const std::vector<double> kExposures = {0.0001, 0.001, 0.01, 0.05};

sc::BracketOptions options(int settle, int frames_per_exposure = 1) {
  sc::BracketOptions o;
  o.exposures_s = kExposures;
  o.settle_frames = settle;
  o.frames_per_exposure = frames_per_exposure;
  o.frame_timeout = std::chrono::milliseconds(1);
  return o;
}

void expect_pure(const std::vector<sc::Frame>& bracket, std::uint64_t id, int per_slot) {
  ASSERT_EQ(bracket.size(), kExposures.size() * static_cast<std::size_t>(per_slot));
  for (std::size_t i = 0; i < bracket.size(); ++i) {
    const auto slot = i / static_cast<std::size_t>(per_slot);
    EXPECT_EQ(bracket[i].bracket_index, static_cast<int>(slot));
    EXPECT_EQ(bracket[i].bracket_id, id);
    EXPECT_EQ(bracket[i].status, sc::FrameStatus::Good);
    EXPECT_DOUBLE_EQ(bracket[i].exposure_requested_s, kExposures[slot]);
    EXPECT_NEAR(ScriptedSource::true_exposure_s(bracket[i]), kExposures[slot], 1e-6)
        << "bracket " << id << " frame " << i << " carries another exposure";
  }
}

}  // namespace

TEST(Bracket, LateExposureWithRegisterReadbackNeedsSettleFrames) {
  // The read-back says "new" at once while frames lag 2 behind: only the settle count saves us.
  Script s;
  s.lag = 2;
  ScriptedSource src(s);
  sc::BracketController bc(src, options(2));
  EXPECT_FALSE(bc.uses_software_trigger());
  for (std::uint64_t b = 0; b < 3; ++b) expect_pure(bc.next_bracket(), b, 1);
  const auto st = bc.stats();
  EXPECT_EQ(st.brackets, 3u);
  EXPECT_EQ(st.frames_accepted, 12u);
  EXPECT_EQ(st.exposure_changes, 12u);
  EXPECT_EQ(st.discarded_settle, 24u);  // 2 per change
  EXPECT_EQ(st.discarded_mismatch, 0u);
}

TEST(Bracket, SettleBelowTheLagWithRegisterReadbackMixesExposures) {
  // The failure the settle count exists for: documents why it must be >= the camera's lag.
  Script s;
  s.lag = 2;
  ScriptedSource src(s);
  sc::BracketController bc(src, options(1));
  const auto bracket = bc.next_bracket();
  int wrong = 0;
  for (std::size_t i = 0; i < bracket.size(); ++i)
    wrong += std::abs(ScriptedSource::true_exposure_s(bracket[i]) - kExposures[i]) > 1e-6;
  EXPECT_GT(wrong, 0);
}

TEST(Bracket, PerFrameReadbackRejectsLateFramesWithoutSettle) {
  Script s;
  s.lag = 3;
  s.readback = Readback::PerFrame;  // like chunk data: the frame's own exposure
  ScriptedSource src(s);
  sc::BracketController bc(src, options(0));
  for (std::uint64_t b = 0; b < 2; ++b) expect_pure(bc.next_bracket(), b, 1);
  EXPECT_EQ(bc.stats().discarded_mismatch, 3u * 8u);  // lag frames per change
  EXPECT_EQ(bc.stats().discarded_settle, 0u);
}

TEST(Bracket, FramesInFlightBeforeTheChangeAreStale) {
  Script s;
  s.queue_depth = 3;  // three frames already stamped when the exposure changes
  ScriptedSource src(s);
  sc::BracketController bc(src, options(0));
  for (std::uint64_t b = 0; b < 2; ++b) expect_pure(bc.next_bracket(), b, 1);
  // 8 changes; the first finds the queue still empty (nothing produced yet).
  EXPECT_EQ(bc.stats().discarded_stale, 3u * 7u);
}

TEST(Bracket, IncompleteFramesAreNeverUsed) {
  Script s;
  s.lag = 1;
  for (std::uint64_t n = 0; n < 40; n += 3) s.incomplete.insert(n);
  ScriptedSource src(s);
  sc::BracketController bc(src, options(1, 2));
  for (std::uint64_t b = 0; b < 3; ++b) expect_pure(bc.next_bracket(), b, 2);
  EXPECT_GT(bc.stats().discarded_not_good, 0u);
  EXPECT_EQ(bc.stats().frames_accepted, 24u);
}

TEST(Bracket, SoftwareTriggerTakesOneFramePerSlot) {
  Script s;
  TriggeredSource src(s);
  auto o = options(0);
  o.trigger = sc::BracketTrigger::Software;
  sc::BracketController bc(src, o);
  EXPECT_TRUE(bc.uses_software_trigger());
  EXPECT_TRUE(src.software_trigger_mode());
  for (std::uint64_t b = 0; b < 3; ++b) expect_pure(bc.next_bracket(), b, 1);
  EXPECT_EQ(src.triggers_, 12);
  EXPECT_EQ(bc.stats().frames_discarded(), 0u);
}

TEST(Bracket, SoftwareTriggerWithALaggingCameraStillNeverMixes) {
  Script s;
  s.lag = 1;
  TriggeredSource src(s);
  sc::BracketController bc(src, options(1));  // Auto picks the trigger
  EXPECT_TRUE(bc.uses_software_trigger());
  for (std::uint64_t b = 0; b < 2; ++b) expect_pure(bc.next_bracket(), b, 1);
  EXPECT_EQ(bc.stats().discarded_settle, 8u);
}

TEST(Bracket, FreeRunningRequestedOnATriggerableSource) {
  Script s;
  TriggeredSource src(s);
  src.set_software_trigger_mode(true);
  auto o = options(0);
  o.trigger = sc::BracketTrigger::FreeRunning;
  sc::BracketController bc(src, o);
  EXPECT_FALSE(bc.uses_software_trigger());
  EXPECT_FALSE(src.software_trigger_mode());
  expect_pure(bc.next_bracket(), 0, 1);
  EXPECT_EQ(src.triggers_, 0);
}

TEST(Bracket, SameExposureTwiceInARowIsNotRewritten) {
  Script s;
  ScriptedSource src(s);
  auto o = options(1);
  o.exposures_s = {0.002, 0.002, 0.004};
  sc::BracketController bc(src, o);
  const auto b = bc.next_bracket();
  ASSERT_EQ(b.size(), 3u);
  EXPECT_EQ(bc.stats().exposure_changes, 2u);
  EXPECT_EQ(b[1].bracket_index, 1);
}

TEST(Bracket, CameraThatNeverAppliesTheExposureFailsLoudly) {
  Script s;
  s.applies_exposure = false;
  s.readback = Readback::PerFrame;
  ScriptedSource src(s);
  auto o = options(0);
  o.max_discards_per_slot = 10;
  sc::BracketController bc(src, o);
  EXPECT_THROW(bc.next_bracket(), skyshade::IoError);
  EXPECT_EQ(bc.stats().discarded_mismatch, 11u);
}

TEST(Bracket, StalledSourceFailsAfterTheTimeoutLimit) {
  Script s;
  s.starve = true;
  ScriptedSource src(s);
  auto o = options(0);
  o.max_timeouts_per_slot = 3;
  sc::BracketController bc(src, o);
  EXPECT_THROW(bc.next_bracket(), skyshade::IoError);
  EXPECT_EQ(bc.stats().timeouts, 3u);
}

TEST(Bracket, SourceWithoutExposureControlIsRefused) {
  Script s;
  s.can_set_exposure = false;
  ScriptedSource src(s);
  sc::BracketController bc(src, options(0));
  EXPECT_THROW(bc.next_bracket(), skyshade::IoError);
}

TEST(Bracket, MissingReadbackRefusedWhenRequired) {
  Script s;
  s.readback = Readback::None;
  ScriptedSource src(s);
  auto o = options(0);
  o.require_readback = true;
  o.max_discards_per_slot = 5;
  sc::BracketController bc(src, o);
  EXPECT_THROW(bc.next_bracket(), skyshade::IoError);
  // Without the requirement the settle count alone decides.
  ScriptedSource src2(s);
  o.require_readback = false;
  sc::BracketController bc2(src2, o);
  expect_pure(bc2.next_bracket(), 0, 1);
}

TEST(Bracket, OptionsAreValidated) {
  Script s;
  ScriptedSource src(s);
  auto bad = [&](auto edit) {
    auto o = options(1);
    edit(o);
    EXPECT_THROW(sc::BracketController(src, o), skyshade::InvalidArgument);
  };
  bad([](sc::BracketOptions& o) { o.exposures_s.clear(); });
  bad([](sc::BracketOptions& o) { o.exposures_s[1] = -1; });
  bad([](sc::BracketOptions& o) { o.exposures_s[1] = std::numeric_limits<double>::quiet_NaN(); });
  bad([](sc::BracketOptions& o) { o.exposures_s[0] = std::numeric_limits<double>::infinity(); });
  bad([](sc::BracketOptions& o) { o.frames_per_exposure = 0; });
  bad([](sc::BracketOptions& o) { o.settle_frames = -1; });
  bad([](sc::BracketOptions& o) { o.readback_tolerance = std::numeric_limits<double>::quiet_NaN(); });
  bad([](sc::BracketOptions& o) { o.frame_timeout = std::chrono::nanoseconds(0); });
  bad([](sc::BracketOptions& o) { o.max_discards_per_slot = 0; });
  bad([](sc::BracketOptions& o) { o.max_timeouts_per_slot = 0; });
  bad([](sc::BracketOptions& o) { o.trigger = sc::BracketTrigger::Software; });  // no trigger
}

// --- The exposure lag, measured from the images (measure_exposure_lag).

sc::ExposureLagOptions lag_options() {
  sc::ExposureLagOptions o;
  o.base_exposure_s = 0.004;  // level 6 % of full scale here (pixel value = exposure in us)
  o.frame_timeout = std::chrono::milliseconds(1);
  return o;
}

// The lag each camera model really has is found, and a controller settled by it never mixes
// exposures (with the register read-back, the case where only the settle count guards).
TEST(ExposureLag, MeasuredLagIsTheCamerasAndMakesBracketsPure) {
  for (const bool triggered : {false, true})
    for (const int depth : {0, 2})
      for (const int lag : {0, 1, 2, 3}) {
        if (triggered && depth > 0) continue;  // a triggered camera has nothing in flight
        SCOPED_TRACE("lag " + std::to_string(lag) + (triggered ? ", triggered" : ", free-running, queue " + std::to_string(depth)));
        Script s;
        s.lag = lag;
        s.queue_depth = depth;
        std::unique_ptr<ScriptedSource> src = triggered ? std::make_unique<TriggeredSource>(s)
                                                        : std::make_unique<ScriptedSource>(s);
        if (triggered) dynamic_cast<TriggeredSource&>(*src).set_software_trigger_mode(true);
        const sc::ExposureLagResult r = sc::measure_exposure_lag(*src, lag_options());
        EXPECT_EQ(r.lag_frames, lag);
        EXPECT_EQ(r.step_lags, std::vector<int>(4, lag));
        EXPECT_EQ(r.software_trigger, triggered);
        EXPECT_NEAR(r.low_level, 4000.0 / 65535, 1e-9);
        EXPECT_NEAR(r.high_level, 16000.0 / 65535, 1e-9);
        EXPECT_EQ(r.settle_frames, lag + (triggered ? 0 : 1));
        sc::BracketController bc(*src, options(1));
        bc.set_settle_frames(r.lag_frames);  // the exact lag suffices for this deterministic camera
        for (std::uint64_t b = 0; b < 3; ++b) expect_pure(bc.next_bracket(), b, 1);
      }
}

// Damaged frames around a change cannot be classified but count as frames: a step whose
// boundary they hide reads high (a frame of settle more than needed), never low.
TEST(ExposureLag, DamagedFramesMakeAStepReadHighNeverLow) {
  Script s;
  s.lag = 3;
  s.incomplete = {3, 19, 20};  // the first step starts at frame 17: 17-19 old, 20 on new
  ScriptedSource src(s);
  const sc::ExposureLagResult r = sc::measure_exposure_lag(src, lag_options());
  ASSERT_EQ(r.step_lags.size(), 4U);
  EXPECT_EQ(r.step_lags[0], 4);  // 17-19 old, 19 and 20 unknown: the first good new frame is 21
  for (int l : r.step_lags) {
    EXPECT_GE(l, 3);
    EXPECT_LE(l, 5);
  }
  EXPECT_GE(r.lag_frames, 3);
  sc::BracketController bc(src, options(1));
  bc.set_settle_frames(r.lag_frames);
  for (std::uint64_t b = 0; b < 3; ++b) expect_pure(bc.next_bracket(), b, 1);
}

TEST(ExposureLag, ScenesItCannotMeasureAreRefusedWithTheLevels) {
  auto refused = [](Script s, sc::ExposureLagOptions o, const std::string& words) {
    ScriptedSource src(s);
    try {
      sc::measure_exposure_lag(src, o);
      ADD_FAILURE() << "measured; expected a refusal with '" << words << "'";
    } catch (const skyshade::IoError& e) {
      EXPECT_NE(std::string(e.what()).find(words), std::string::npos) << e.what();
    }
  };
  Script s;
  auto o = lag_options();
  o.base_exposure_s = 0.0005;  // 0.8 % of full scale
  refused(s, o, "too dark");
  o = lag_options();
  o.max_level = 0.2;           // the higher exposure's 24 % counts as clipping
  refused(s, o, "clips");
  Script frozen;
  frozen.applies_exposure = false;  // the level never moves from the initial 1000 us (1.5 %)
  o = lag_options();
  o.min_level = 0.01;
  refused(frozen, o, "does not follow the exposure");
  Script slow;
  slow.lag = 14;  // more than frames_per_step - 3 old frames
  refused(slow, lag_options(), "raise frames_per_step");
  Script starved;
  starved.starve = true;
  refused(starved, lag_options(), "no frame from");
  Script fixed;
  fixed.can_set_exposure = false;
  refused(fixed, lag_options(), "cannot set its exposure");
}

// A level that jumps back after the change is a moving scene, not a lag: refused.
TEST(ExposureLag, AFlickeringSceneIsRefused) {
  class Flicker : public ScriptedSource {
   public:
    using ScriptedSource::ScriptedSource;
    std::optional<sc::Frame> next(std::chrono::nanoseconds t) override {
      auto f = ScriptedSource::next(t);
      if (f && ++count_ == 20) {  // the fourth frame after the first step: back to 4000 us
        f->data = {0xa0, 0x0f, 0xa0, 0x0f};
      }
      return f;
    }
    int count_ = 0;
  };
  Flicker src(Script{});
  try {
    sc::measure_exposure_lag(src, lag_options());
    ADD_FAILURE() << "measured";
  } catch (const skyshade::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("flickers"), std::string::npos) << e.what();
  }
}

// Without --lag-probe-us the CLIs probe at the bracket's geometric mean.
TEST(ExposureLag, ProbeExposureIsTheBracketsGeometricMean) {
  EXPECT_NEAR(sc::lag_probe_exposure_s({0.001, 0.004, 0.016}), 0.004, 1e-15);
  EXPECT_DOUBLE_EQ(sc::lag_probe_exposure_s({0.002}), 0.002);
  EXPECT_THROW(sc::lag_probe_exposure_s({}), skyshade::InvalidArgument);
  EXPECT_THROW(sc::lag_probe_exposure_s({0.001, 0}), skyshade::InvalidArgument);
  EXPECT_THROW(sc::lag_probe_exposure_s({0.001, std::numeric_limits<double>::quiet_NaN()}), skyshade::InvalidArgument);
}

TEST(ExposureLag, OptionsAreValidated) {
  auto bad = [](auto edit) {
    auto o = lag_options();
    edit(o);
    EXPECT_THROW(o.validate(), skyshade::InvalidArgument);
  };
  bad([](sc::ExposureLagOptions& o) { o.base_exposure_s = 0; });
  bad([](sc::ExposureLagOptions& o) { o.base_exposure_s = std::numeric_limits<double>::quiet_NaN(); });
  bad([](sc::ExposureLagOptions& o) { o.ratio = 1.2; });
  bad([](sc::ExposureLagOptions& o) { o.steps = 0; });
  bad([](sc::ExposureLagOptions& o) { o.frames_per_step = 3; });
  bad([](sc::ExposureLagOptions& o) { o.stride = 0; });
  bad([](sc::ExposureLagOptions& o) { o.min_level = 0.96; });
  bad([](sc::ExposureLagOptions& o) { o.max_timeouts = 0; });
  Script s;
  ScriptedSource src(s);
  sc::BracketController bc(src, options(1));
  EXPECT_THROW(bc.set_settle_frames(-1), skyshade::InvalidArgument);
  EXPECT_THROW(bc.set_settle_frames(1000), skyshade::InvalidArgument);  // above max_discards_per_slot
  bc.set_settle_frames(2);
  EXPECT_EQ(bc.settle_frames(), 2);
}
