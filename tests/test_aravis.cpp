// Aravis on the real stack over loopback: the in-process fake GigE Vision camera sends images of
// our own over real GVSP (arv_fake_camera_set_fill_pattern), and arv-fake-gv-camera-0.8 runs as
// a subprocess for packet loss and for a camera killed mid-stream. Every test of this binary
// holds the CTest resource lock aravis_loopback (two network fakes on 127.0.0.1 mix traffic).
#include <gtest/gtest.h>
#include <arv.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <mutex>
#include <thread>

#include "skyshade/capture/aravis_source.hpp"
#include "skyshade/capture/bracket.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/error.hpp"

extern char** environ;

namespace sc = skyshade::capture;
using namespace std::chrono_literals;

namespace {

// --- Images of our own: a 16-byte header (frame counter, exposure in us, gain) and then bytes
// from a counter-seeded generator, so a receiver can rebuild the exact image from its header.
std::uint64_t mix(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ull;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
  return x ^ (x >> 31);
}

// Set by a test before it starts a source: images of one level instead of random bytes.
std::atomic<bool> g_level_images{false};

void make_image(std::uint8_t* d, std::size_t size, std::uint64_t counter, std::uint32_t exposure_us,
                std::uint32_t gain) {
  std::uint8_t header[16] = {};
  std::memcpy(header, &counter, 8);
  std::memcpy(header + 8, &exposure_us, 4);
  std::memcpy(header + 12, &gain, 4);
  const std::size_t h = std::min<std::size_t>(16, size);
  std::memcpy(d, header, h);
  if (g_level_images) {  // a still scene whose level follows the exposure: 1 ms -> 15 of 255
    std::memset(d + h, static_cast<int>(std::min<std::uint32_t>(255, exposure_us / 64)), size - h);
    return;
  }
  for (std::size_t i = h; i < size; i += 8) {
    const std::uint64_t r = mix(counter * 0x100000001b3ull + i);
    std::memcpy(d + i, &r, std::min<std::size_t>(8, size - i));
  }
}

struct Header {
  std::uint64_t counter;
  std::uint32_t exposure_us;
  std::uint32_t gain;
};
Header header_of(const sc::Frame& f) {
  Header h{};
  if (f.data.size() < 16) return h;  // a flagged (empty) frame has no header
  std::memcpy(&h.counter, f.data.data(), 8);
  std::memcpy(&h.exposure_us, f.data.data() + 8, 4);
  std::memcpy(&h.gain, f.data.data() + 12, 4);
  return h;
}

std::atomic<std::uint64_t> g_counter{0};

// The fake sends width x height x bytes-per-pixel bytes of the buffer (it checked the buffer
// holds them before calling us); arv_buffer_get_data's size is the received size, 0 here.
void fill_pattern(ArvBuffer* buffer, void* /*data*/, guint32 exposure_us, guint32 gain,
                  ArvPixelFormat format) {
  auto* d = static_cast<std::uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, nullptr)));
  const auto size = static_cast<std::size_t>(arv_buffer_get_image_width(buffer)) *
                    static_cast<std::size_t>(arv_buffer_get_image_height(buffer)) *
                    (ARV_PIXEL_FORMAT_BIT_PER_PIXEL(format) / 8);
  make_image(d, size, g_counter++, exposure_us, gain);
}

struct GObjectUnref {
  void operator()(gpointer p) const {
    if (p != nullptr) g_object_unref(p);
  }
};

// The in-process fake: a real GVCP/GVSP server thread on 127.0.0.1 inside this test process.
class InProcessFake : public ::testing::Test {
 protected:
  static constexpr const char* kSerial = "SKYTEST";
  static constexpr const char* kId = "Aravis-Fake-SKYTEST";
  void SetUp() override {
    fake_.reset(arv_gv_fake_camera_new("127.0.0.1", kSerial));
    ASSERT_TRUE(fake_ && arv_gv_fake_camera_is_running(fake_.get()))
        << "cannot start the in-process fake GigE Vision camera on 127.0.0.1";
    arv_fake_camera_set_fill_pattern(arv_gv_fake_camera_get_fake_camera(fake_.get()),
                                     fill_pattern, nullptr);
  }
  void TearDown() override { fake_.reset(); }

  static sc::AravisOptions options() {
    sc::AravisOptions o;
    o.device_id = kId;
    o.width = 256;
    o.height = 192;
    o.frame_rate_hz = 100;
    o.exposure_s = 0.002;
    return o;
  }

  // Checks a Good frame against the image its header says the fake rendered, byte for byte.
  static void expect_injected(const sc::Frame& f) {
    ASSERT_EQ(f.status, sc::FrameStatus::Good);
    ASSERT_GE(f.data.size(), 16u);
    const Header h = header_of(f);
    std::vector<std::uint8_t> want(f.data.size());
    make_image(want.data(), want.size(), h.counter, h.exposure_us, h.gain);
    EXPECT_EQ(std::memcmp(want.data(), f.data.data(), want.size()), 0)
        << "frame " << f.sequence << " differs from the injected image " << h.counter;
  }

  std::unique_ptr<ArvGvFakeCamera, GObjectUnref> fake_;
};

// --- arv-fake-gv-camera-0.8 as a subprocess.
class FakeProcess {
 public:
  FakeProcess(std::string serial, int lost_per_thousand = 0)
      : serial_(std::move(serial)), lost_(lost_per_thousand) {}
  ~FakeProcess() { stop(SIGINT); }
  void start() {
    std::vector<std::string> args = {SKYSHADE_ARV_FAKE_GV_CAMERA, "-i", "127.0.0.1", "-s", serial_};
    if (lost_ > 0) {
      args.push_back("-r");
      args.push_back(std::to_string(lost_));
    }
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    ASSERT_EQ(posix_spawn(&pid_, argv[0], nullptr, nullptr, argv.data(), environ), 0)
        << "cannot run " << argv[0];
  }
  // SIGINT: the fake's clean shutdown; SIGKILL: a camera that vanishes.
  void stop(int sig) {
    if (pid_ <= 0) return;
    kill(pid_, sig);
    waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }
  std::string id() const { return "Aravis-Fake-" + serial_; }

 private:
  std::string serial_;
  int lost_;
  pid_t pid_ = -1;
};

// Wall-clock limits in these tests only stop a hang: far above anything a loaded machine takes.
constexpr std::int64_t kHangGuardNs = 60'000'000'000;
constexpr auto kHangGuard = 60s;

bool have_fake_binary() { return std::strlen(SKYSHADE_ARV_FAKE_GV_CAMERA) > 0; }

// Opens and starts the fake once it answers and lets us take control: a lost client of the
// previous test (Aravis releases it on a background thread, ~10 s) can still hold the control
// privilege of the 127.0.0.1 camera for a moment ("Controller privilege required").
std::unique_ptr<sc::AravisSource> open_when_up(const sc::AravisOptions& o) {
  const auto t0 = sc::monotonic_now_ns();
  for (;;) {
    try {
      auto src = std::make_unique<sc::AravisSource>(o);
      src->start();
      return src;
    } catch (const skyshade::IoError&) {
      if (sc::monotonic_now_ns() - t0 > kHangGuardNs) throw;  // a hang guard, never a deadline
      std::this_thread::sleep_for(100ms);
    }
  }
}

// --- The killed-camera test's records: every event in order, and every frame handed out.
class EventLog {
 public:
  void add(sc::AravisEvent e, const std::string& detail) {
    std::lock_guard<std::mutex> lock(mu_);
    events_.emplace_back(e, detail);
  }
  std::size_t size() const {
    std::lock_guard<std::mutex> lock(mu_);
    return events_.size();
  }
  std::pair<sc::AravisEvent, std::string> at(std::size_t i) const {
    std::lock_guard<std::mutex> lock(mu_);
    return events_.at(i);
  }
  // "lost reconnect-failed reconnected" from event `from` on: what the assertions compare.
  std::string kinds(std::size_t from = 0) const {
    std::lock_guard<std::mutex> lock(mu_);
    std::string out;
    for (std::size_t i = from; i < events_.size(); ++i)
      out += (out.empty() ? "" : " ") + std::string(sc::to_string(events_[i].first));
    return out;
  }
  std::string describe() const {
    std::lock_guard<std::mutex> lock(mu_);
    std::string out;
    for (const auto& [e, d] : events_) out += std::string("\n  ") + sc::to_string(e) + ": " + d;
    return out;
  }

 private:
  mutable std::mutex mu_;
  std::vector<std::pair<sc::AravisEvent, std::string>> events_;
};

// Every frame next() handed out, by status, and the sequence numbers skipped between them
// (counted as the source counts them: a late buffer is no gap), to hold against SourceStats.
struct FrameTally {
  std::uint64_t good = 0, flagged = 0, gaps = 0, late = 0, max_seq = 0;
  bool any = false;
  std::int64_t last_returned_ns = 0;      // host time just after the last frame came back
  std::int64_t previous_returned_ns = 0;  // ... and the one before it
  void add(const sc::Frame& f) {
    if (any && f.sequence > max_seq + 1) gaps += f.sequence - max_seq - 1;
    if (any && f.sequence <= max_seq) {
      ++late;
      EXPECT_NE(f.status, sc::FrameStatus::Good) << "a Good frame out of order: " << f.sequence;
    }
    max_seq = any ? std::max(max_seq, f.sequence) : f.sequence;
    any = true;
    ++(f.status == sc::FrameStatus::Good ? good : flagged);
    previous_returned_ns = last_returned_ns;
    last_returned_ns = sc::monotonic_now_ns();
  }
};

// Polls GigE discovery until the camera answers (a GVCP broadcast: it takes no control).
void wait_until_listed(const std::string& id) {
  const auto t0 = sc::monotonic_now_ns();
  for (;;) {
    for (const auto& d : sc::list_aravis_devices())
      if (d.camera_id == "aravis:" + id) return;
    ASSERT_LT(sc::monotonic_now_ns() - t0, kHangGuardNs) << id << " never answered discovery";
    std::this_thread::sleep_for(20ms);
  }
}

}  // namespace

TEST(AravisFormats, MappingCarriesEveryBit) {
  auto m = sc::map_aravis_pixel_format(ARV_PIXEL_FORMAT_MONO_12);
  ASSERT_TRUE(m);
  EXPECT_EQ(m->format, sc::PixelFormat::Mono16);
  EXPECT_EQ(m->bits_per_sample, 12);
  m = sc::map_aravis_pixel_format(ARV_PIXEL_FORMAT_BAYER_GB_10);
  ASSERT_TRUE(m);
  EXPECT_EQ(m->format, sc::PixelFormat::BayerGB16);
  EXPECT_EQ(m->bits_per_sample, 10);
  m = sc::map_aravis_pixel_format(ARV_PIXEL_FORMAT_BAYER_BG_8);
  ASSERT_TRUE(m);
  EXPECT_EQ(m->format, sc::PixelFormat::BayerBG8);
  m = sc::map_aravis_pixel_format(ARV_PIXEL_FORMAT_MONO_12_PACKED);
  ASSERT_TRUE(m);
  EXPECT_EQ(m->packing, sc::AravisFormatMapping::Packing::Mono12Packed);
  // Formats we would have to convert lossily are refused, not guessed.
  EXPECT_FALSE(sc::map_aravis_pixel_format(ARV_PIXEL_FORMAT_MONO_8_SIGNED));
  EXPECT_FALSE(sc::map_aravis_pixel_format(0xdeadbeef));
}

TEST(AravisFormats, Unpack12BitBothPackings) {
  const std::vector<std::uint16_t> px = {0xabc, 0x123, 0xfff, 0x000, 0x801};
  // Pack by the definitions in the header, then unpack.
  std::vector<std::uint8_t> gige, pfnc;
  for (std::size_t i = 0; i < px.size(); i += 2) {
    const std::uint16_t a = px[i], b = i + 1 < px.size() ? px[i + 1] : 0;
    gige.insert(gige.end(), {static_cast<std::uint8_t>(a >> 4),
                             static_cast<std::uint8_t>((a & 0xf) | ((b & 0xf) << 4)),
                             static_cast<std::uint8_t>(b >> 4)});
    pfnc.insert(pfnc.end(), {static_cast<std::uint8_t>(a & 0xff),
                             static_cast<std::uint8_t>((a >> 8) | ((b & 0xf) << 4)),
                             static_cast<std::uint8_t>(b >> 4)});
  }
  std::vector<std::uint16_t> out(px.size());
  sc::unpack_mono12_packed(gige.data(), px.size(), out.data());
  EXPECT_EQ(out, px);
  sc::unpack_mono12p(pfnc.data(), px.size(), out.data());
  EXPECT_EQ(out, px);
}

TEST(AravisOptionsTest, BadValuesAreRefused) {
  auto bad = [](auto edit) {
    sc::AravisOptions o;
    o.device_id = "nowhere";
    edit(o);
    EXPECT_THROW(o.validate(), skyshade::InvalidArgument);
  };
  bad([](sc::AravisOptions& o) { o.exposure_s = -1; });
  bad([](sc::AravisOptions& o) { o.exposure_s = std::nan(""); });
  bad([](sc::AravisOptions& o) { o.n_buffers = 1; });
  bad([](sc::AravisOptions& o) { o.packet_size = 70000; });
  bad([](sc::AravisOptions& o) { o.width = 0; });
  bad([](sc::AravisOptions& o) { o.gain = INFINITY; });
  bad([](sc::AravisOptions& o) { o.reconnect_max_backoff = 1ms; });
  bad([](sc::AravisOptions& o) { o.give_up_after_attempts = -1; });
}

TEST(AravisOpen, MissingCameraIsAnIoErrorNamingIt) {
  sc::AravisOptions o;
  o.device_id = "Aravis-Fake-NOSUCHCAMERA";
  try {
    sc::AravisSource s(o);
    FAIL() << "opened a camera that does not exist";
  } catch (const skyshade::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("NOSUCHCAMERA"), std::string::npos) << e.what();
  }
}

TEST_F(InProcessFake, IsListed) {
  bool found = false;
  for (const auto& d : sc::list_aravis_devices())
    if (d.camera_id == std::string("aravis:") + kId) {
      found = true;
      EXPECT_EQ(d.protocol, "GigEVision");
      EXPECT_EQ(d.serial, kSerial);
      EXPECT_EQ(d.address, "127.0.0.1");
    }
  EXPECT_TRUE(found);
}

TEST_F(InProcessFake, Mono8FramesAreBitIdenticalToTheInjectedImages) {
  sc::AravisSource src(options());
  EXPECT_EQ(src.info().camera_id, std::string("aravis:") + kId);
  src.start();
  std::uint64_t last_seq = 0, last_counter = 0;
  std::int64_t last_device = 0;
  // Every Good frame must be the injected image, byte for byte, and in order. Under a loaded
  // machine (the sanitizer suite on 2 cores) a loopback frame can miss its deadline: it must
  // then come flagged (Timeout / Incomplete, empty), counted, and never as a Good frame.
  int good = 0, flagged = 0;
  bool after_flagged = false;
  for (int i = 0; good < 30 && i < 90; ++i) {
    const auto before = sc::monotonic_now_ns();
    auto f = src.next(2s);
    ASSERT_TRUE(f) << "no frame " << i;
    if (f->status != sc::FrameStatus::Good) {
      ++flagged;
      after_flagged = true;
      EXPECT_TRUE(f->data.empty() || f->status == sc::FrameStatus::Incomplete) << "a flagged frame kept its data";
      continue;
    }
    ++good;
    EXPECT_EQ(f->format, sc::PixelFormat::Mono8);
    EXPECT_EQ(f->width, 256);
    EXPECT_EQ(f->height, 192);
    EXPECT_EQ(f->data.size(), 256u * 192u);
    expect_injected(*f);
    const Header h = header_of(*f);
    EXPECT_EQ(h.exposure_us, 2000u);
    EXPECT_DOUBLE_EQ(f->exposure_requested_s, 0.002);
    EXPECT_DOUBLE_EQ(f->exposure_readback_s, 0.002);
    EXPECT_LE(f->t.host_monotonic_ns, sc::monotonic_now_ns());
    EXPECT_GT(f->t.host_monotonic_ns, before - 1'000'000'000);
    EXPECT_NEAR(static_cast<double>(f->t.wall_ns), static_cast<double>(sc::wall_now_ns()), 2e9);
    if (good > 1) {
      if (after_flagged) {
        EXPECT_GT(f->sequence, last_seq);
        EXPECT_GT(h.counter, last_counter);
      } else {
        EXPECT_EQ(f->sequence, last_seq + 1);  // across the 16-bit block id wrap too
        EXPECT_EQ(h.counter, last_counter + 1);
      }
      EXPECT_GT(f->t.device_ns, last_device);
    }
    after_flagged = false;
    last_seq = f->sequence;
    last_counter = h.counter;
    last_device = f->t.device_ns;
  }
  EXPECT_EQ(good, 30) << flagged << " frames flagged";
  EXPECT_LE(flagged, 30);
  const auto s = src.stats();
  EXPECT_EQ(s.frames_good, static_cast<std::uint64_t>(good));
  EXPECT_GE(s.frames_incomplete + s.frames_timeout + s.frames_corrupt, static_cast<std::uint64_t>(flagged));
  if (flagged == 0) {
    EXPECT_EQ(s.sequence_gaps, 0u);
    EXPECT_EQ(s.packets_lost, 0u);
  }
  RecordProperty("frames_flagged", flagged);
  src.stop();
}

TEST_F(InProcessFake, Mono16AndBayerKeepTheirLayout) {
  for (const char* fmt : {"Mono16", "BayerRG8", "BayerBG8"}) {
    auto o = options();
    o.pixel_format = fmt;
    sc::AravisSource src(o);
    src.start();
    auto f = src.next(2s);
    ASSERT_TRUE(f) << fmt;
    EXPECT_STREQ(sc::to_string(f->format), fmt);
    EXPECT_EQ(f->bits_per_sample, std::string(fmt) == "Mono16" ? 16 : 8);
    EXPECT_EQ(f->data.size(), 256u * 192u * static_cast<std::size_t>(sc::bytes_per_pixel(f->format)));
    expect_injected(*f);
    src.stop();
  }
}

TEST_F(InProcessFake, UnknownPixelFormatIsRefused) {
  auto o = options();
  o.pixel_format = "Mono12Packed";  // the fake has no such entry
  EXPECT_THROW(sc::AravisSource{o}, skyshade::IoError);
}

TEST_F(InProcessFake, ExposureAndGainAreAppliedAndReadBack) {
  sc::AravisSource src(options());
  src.start();
  ASSERT_TRUE(src.set_exposure_s(0.0123456));
  EXPECT_NEAR(src.link_stats().exposure_readback_s, 0.012345, 1.5e-6);  // us steps
  ASSERT_TRUE(src.set_gain_db(3));
  // The fake renders with the register values: within a few frames the images say so.
  bool seen = false;
  for (int i = 0; i < 20 && !seen; ++i) {
    auto f = src.next(2s);
    ASSERT_TRUE(f);
    const Header h = header_of(*f);
    seen = h.exposure_us == 12345 && h.gain == 3;
  }
  EXPECT_TRUE(seen);
  EXPECT_THROW(src.set_exposure_s(-1), skyshade::InvalidArgument);
}

TEST_F(InProcessFake, SoftwareTriggeredBracketNeverMixesExposures) {
  sc::AravisSource src(options());
  sc::BracketOptions bo;
  bo.exposures_s = {0.001, 0.004, 0.016};
  bo.settle_frames = 0;
  sc::BracketController bc(src, bo);
  ASSERT_TRUE(bc.uses_software_trigger());
  src.start();
  for (std::uint64_t b = 0; b < 4; ++b) {
    const auto frames = bc.next_bracket();
    ASSERT_EQ(frames.size(), 3u);
    for (std::size_t k = 0; k < 3; ++k) {
      expect_injected(frames[k]);
      EXPECT_EQ(frames[k].bracket_index, static_cast<int>(k));
      EXPECT_EQ(frames[k].bracket_id, b);
      // What the fake actually rendered with, from inside the image:
      EXPECT_EQ(header_of(frames[k]).exposure_us,
                static_cast<std::uint32_t>(std::lround(bo.exposures_s[k] * 1e6)));
    }
  }
  EXPECT_EQ(bc.stats().frames_accepted, 12u);
  EXPECT_EQ(bc.stats().triggers, 12u);
}

TEST_F(InProcessFake, FreeRunningBracketNeverMixesExposures) {
  auto o = options();
  o.frame_rate_hz = 200;
  sc::AravisSource src(o);
  sc::BracketOptions bo;
  bo.exposures_s = {0.0005, 0.002, 0.008};
  bo.trigger = sc::BracketTrigger::FreeRunning;
  bo.settle_frames = 1;  // a frame rendered before the write may still be on the wire
  bo.frames_per_exposure = 2;
  sc::BracketController bc(src, bo);
  src.start();
  for (std::uint64_t b = 0; b < 4; ++b) {
    const auto frames = bc.next_bracket();
    ASSERT_EQ(frames.size(), 6u);
    for (std::size_t i = 0; i < frames.size(); ++i) {
      expect_injected(frames[i]);
      EXPECT_EQ(header_of(frames[i]).exposure_us,
                static_cast<std::uint32_t>(std::lround(bo.exposures_s[i / 2] * 1e6)))
          << "bracket " << b << " frame " << i;
    }
  }
  EXPECT_GT(bc.stats().frames_discarded(), 0u);
}

// The exposure lag of the fake, measured from its images over real GVSP: none under a software
// trigger (it renders at the trigger); free-running, a frame rendered before the write may still
// be on the wire. Brackets settled by the measurement carry the exposure they asked for.
TEST_F(InProcessFake, ExposureLagIsMeasuredAndSettlesTheBrackets) {
  g_level_images = true;
  for (const bool triggered : {true, false}) {
    SCOPED_TRACE(triggered ? "software trigger" : "free-running");
    auto o = options();
    o.frame_rate_hz = 200;
    sc::AravisSource src(o);
    sc::BracketOptions bo;
    bo.exposures_s = {0.001, 0.004, 0.016};
    bo.trigger = triggered ? sc::BracketTrigger::Software : sc::BracketTrigger::FreeRunning;
    sc::BracketController bc(src, bo);
    src.start();
    sc::ExposureLagOptions lo;
    lo.base_exposure_s = 0.001;
    const sc::ExposureLagResult r = sc::measure_exposure_lag(src, lo);
    EXPECT_EQ(r.software_trigger, triggered);
    EXPECT_NEAR(r.low_level, 15.0 / 255, 1e-6);
    EXPECT_NEAR(r.high_level, 62.0 / 255, 1e-6);
    if (triggered) {
      EXPECT_EQ(r.lag_frames, 0);
      EXPECT_EQ(r.settle_frames, 0);
    }
    EXPECT_LE(r.lag_frames, 2);
    EXPECT_EQ(r.settle_frames, r.lag_frames + (triggered ? 0 : 1));
    std::string steps;
    for (int l : r.step_lags) steps += " " + std::to_string(l);
    std::printf("fake, %s: lag %d frames (steps:%s), settle %d, %llu frames taken\n",
                triggered ? "software trigger" : "free-running", r.lag_frames, steps.c_str(), r.settle_frames,
                static_cast<unsigned long long>(r.frames));
    bc.set_settle_frames(r.settle_frames);
    for (std::uint64_t b = 0; b < 3; ++b) {
      const auto frames = bc.next_bracket();
      ASSERT_EQ(frames.size(), 3u);
      for (std::size_t k = 0; k < 3; ++k) {
        expect_injected(frames[k]);
        EXPECT_EQ(header_of(frames[k]).exposure_us, static_cast<std::uint32_t>(std::lround(bo.exposures_s[k] * 1e6)))
            << "bracket " << b << " frame " << k << ", settle " << r.settle_frames;
      }
    }
    src.stop();
  }
  g_level_images = false;
}

TEST(AravisSubprocess, PacketLossIsCountedAndNeverPassedOnAsGood) {
  if (!have_fake_binary()) GTEST_SKIP() << "arv-fake-gv-camera-0.8 not found at configure time";
  FakeProcess fake("SKYLOSS", 30);  // 3% of GVSP packets dropped, never resent
  fake.start();
  sc::AravisOptions o;
  o.device_id = fake.id();
  o.width = 512;
  o.height = 512;
  o.frame_rate_hz = 50;
  o.packet_resend = false;
  o.packet_timeout = 5ms;
  o.frame_retention = 50ms;
  auto src = open_when_up(o);  // started
  int good = 0, bad = 0;
  for (int i = 0; i < 60; ++i) {
    auto f = src->next(2s);
    ASSERT_TRUE(f);
    if (f->status == sc::FrameStatus::Good) {
      ++good;
      EXPECT_EQ(f->data.size(), 512u * 512u);
    } else {
      ++bad;
      EXPECT_TRUE(f->data.empty()) << "a damaged frame carries no pixels";
    }
  }
  const auto s = src->stats();
  EXPECT_EQ(s.frames_good, static_cast<std::uint64_t>(good));
  EXPECT_EQ(s.frames_incomplete + s.frames_timeout + s.frames_corrupt,
            static_cast<std::uint64_t>(bad));
  // 512x512 Mono8 is ~180 packets a frame: at 3% nearly every frame loses one.
  EXPECT_GT(bad, 30);
  EXPECT_GT(s.packets_lost, 60u);
  src->stop();
}

// A camera killed mid-stream, restarted, and killed for good. Pass/fail rests on what the
// source reports and in which order (its event log, link and frame statistics), never on how
// long anything took: the wall clock only guards against a hang (60 s). The decisions the source
// makes on its own clock have margins no load reaches: lost_after 2 s of silence on a 50 fps
// loopback stream; giving up is a count of failed attempts. Latencies are printed, not asserted.
TEST(AravisSubprocess, KilledCameraIsReportedReconnectedAndReconfigured) {
  if (!have_fake_binary()) GTEST_SKIP() << "arv-fake-gv-camera-0.8 not found at configure time";
  FakeProcess fake("SKYKILL");
  fake.start();
  EventLog log;
  sc::AravisOptions o;
  o.device_id = fake.id();
  o.width = 320;
  o.height = 240;
  o.frame_rate_hz = 50;
  o.exposure_s = 0.0033;  // the restarted fake comes back at its default 10 ms
  o.lost_after = 2000ms;
  o.reconnect_max_backoff = 400ms;
  o.give_up_after = 600s;  // never reached: the attempts below decide
  o.give_up_after_attempts = 3;
  o.on_event = [&](sc::AravisEvent e, const std::string& detail) { log.add(e, detail); };
  auto src = open_when_up(o);  // started
  FrameTally tally;
  for (int i = 0; i < 10; ++i) {
    auto f = src->next(kHangGuard);
    ASSERT_TRUE(f) << "no frame " << i;
    tally.add(*f);
  }
  ASSERT_EQ(log.size(), 0u) << "events before the camera was killed:" << log.describe();

  // 1. Killed: reported lost once, by the silence timer (not Aravis' later control-lost).
  fake.stop(SIGKILL);
  const auto killed_ns = sc::monotonic_now_ns();
  const std::uint64_t frames_before_kill = tally.good + tally.flagged;
  while (src->link_stats().losses == 0) {
    if (auto f = src->next(50ms)) tally.add(*f);
    ASSERT_LT(sc::monotonic_now_ns() - killed_ns, kHangGuardNs) << "loss not reported";
  }
  // Frames the host had already received come out first: at most the stream's buffers.
  const std::uint64_t late_frames = tally.good + tally.flagged - frames_before_kill;
  EXPECT_LE(late_frames, static_cast<std::uint64_t>(o.n_buffers));
  auto link = src->link_stats();
  EXPECT_FALSE(link.connected);
  EXPECT_EQ(link.losses, 1u);
  ASSERT_GE(log.size(), 1u);
  EXPECT_EQ(log.at(0).first, sc::AravisEvent::Lost);
  EXPECT_NE(log.at(0).second.find("SKYKILL: no frame for 2000 ms"), std::string::npos) << log.at(0).second;
  // The silence was timed from the last frame handed out, and never declared early.
  EXPECT_GT(link.last_frame_before_loss_host_ns, tally.previous_returned_ns);
  EXPECT_LE(link.last_frame_before_loss_host_ns, tally.last_returned_ns);
  EXPECT_GE(link.last_loss_host_ns - link.last_frame_before_loss_host_ns,
            std::chrono::nanoseconds(o.lost_after).count());
  // A next() call attempts at most once after its deadline, so the loop above made <= 1.
  EXPECT_LE(link.reconnect_attempts, 1u);
  EXPECT_EQ(link.reconnect_failures, link.reconnect_attempts);
  const std::uint64_t failed_while_dead = link.reconnect_failures;
  const double silence_s = static_cast<double>(link.last_loss_host_ns - link.last_frame_before_loss_host_ns) * 1e-9;
  const double kill_to_loss_s = static_cast<double>(link.last_loss_host_ns - killed_ns) * 1e-9;

  // 2. Restarted: once it answers discovery, the next attempt reconnects and re-applies.
  fake.start();
  wait_until_listed(fake.id());
  const std::size_t events_at_listed = log.size();
  const std::uint64_t seq_before = tally.max_seq;
  const auto listed_ns = sc::monotonic_now_ns();
  std::optional<sc::Frame> f;
  while (!f) {
    f = src->next(100ms);
    ASSERT_LT(sc::monotonic_now_ns() - listed_ns, kHangGuardNs) << "no reconnect:" << log.describe();
  }
  const double listed_to_frame_s = static_cast<double>(sc::monotonic_now_ns() - listed_ns) * 1e-9;
  EXPECT_EQ(log.kinds(events_at_listed), "reconnected") << log.describe();
  EXPECT_EQ(f->sequence, seq_before + 1) << "the sequence continues after the last one handed out";
  link = src->link_stats();
  EXPECT_TRUE(link.connected);
  EXPECT_EQ(link.failures_since_loss, 0u);
  EXPECT_EQ(src->stats().reconnects, 1u);
  // Settings re-applied on the fresh camera (read back from it) on every frame that follows.
  int good_after = 0;
  for (int i = 0; good_after < 10; ++i) {
    ASSERT_LT(i, 100) << "too few Good frames after the reconnect";
    if (i > 0) f = src->next(kHangGuard);
    ASSERT_TRUE(f);
    tally.add(*f);
    EXPECT_NEAR(f->exposure_readback_s, 0.0033, 1e-6);
    EXPECT_DOUBLE_EQ(f->exposure_requested_s, 0.0033);
    if (f->status != sc::FrameStatus::Good) continue;
    ++good_after;
    EXPECT_EQ(f->format, sc::PixelFormat::Mono8);
    EXPECT_EQ(f->width, 320);
    EXPECT_EQ(f->height, 240);
    EXPECT_EQ(f->data.size(), 320u * 240u);
  }
  EXPECT_EQ(log.kinds(), "lost " + std::string(failed_while_dead ? "reconnect-failed " : "") + "reconnected");

  // 3. Gone for good: exactly give_up_after_attempts failures after the loss, then IoError.
  const std::size_t events_at_second_kill = log.size();
  fake.stop(SIGKILL);
  const auto gone_ns = sc::monotonic_now_ns();
  std::string gave_up;
  for (;;) {
    try {
      if (auto g = src->next(100ms)) tally.add(*g);
    } catch (const skyshade::IoError& e) {
      gave_up = e.what();
      break;
    }
    ASSERT_LT(sc::monotonic_now_ns() - gone_ns, kHangGuardNs) << "never gave up:" << log.describe();
  }
  EXPECT_EQ(log.kinds(events_at_second_kill), "lost reconnect-failed reconnect-failed reconnect-failed")
      << log.describe();
  EXPECT_NE(gave_up.find("aravis:Aravis-Fake-SKYKILL"), std::string::npos) << gave_up;
  EXPECT_NE(gave_up.find("(3 failed reconnect attempts)"), std::string::npos) << gave_up;
  link = src->link_stats();
  EXPECT_EQ(link.losses, 2u);
  EXPECT_EQ(link.failures_since_loss, 3u);
  EXPECT_EQ(link.reconnect_attempts, failed_while_dead + 1 + 3);
  EXPECT_EQ(link.reconnect_failures, failed_while_dead + 3);

  // No frame silently dropped: what came out, by status, and the gaps between, are what the
  // source counted.
  const auto s = src->stats();
  EXPECT_EQ(s.frames_good, tally.good);
  EXPECT_EQ(s.frames_incomplete + s.frames_timeout + s.frames_corrupt, tally.flagged);
  EXPECT_EQ(s.sequence_gaps, tally.gaps);
  EXPECT_EQ(s.reconnects, 1u);
  std::printf("[ info ] silence before the loss %.3f s (lost_after %.3f s), SIGKILL -> loss %.3f s, "
              "%llu late frames; discovery -> streaming %.3f s; gave up %.3f s after the 2nd kill; "
              "frames %llu good, %llu flagged, %llu gaps, %llu late\n",
              silence_s, std::chrono::duration<double>(o.lost_after).count(), kill_to_loss_s,
              static_cast<unsigned long long>(late_frames), listed_to_frame_s,
              static_cast<double>(sc::monotonic_now_ns() - gone_ns) * 1e-9,
              static_cast<unsigned long long>(tally.good), static_cast<unsigned long long>(tally.flagged),
              static_cast<unsigned long long>(tally.gaps), static_cast<unsigned long long>(tally.late));
}
