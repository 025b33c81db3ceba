// Recorder, recording format, check and replay: round trips bit for bit, crashes (SIGKILL of a
// recording child), disk full (a real small tmpfs when mountable, and ENOSPC through the write
// seam), corrupt frames, truncated indexes, gaps and reordering.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/mount.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <atomic>
#include <cerrno>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/crc32c.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/capture/replay.hpp"

namespace fs = std::filesystem;
using namespace skyshade::capture;

namespace {

std::string temp_dir(const std::string& name) {
  const fs::path p = fs::temp_directory_path() /
                     ("skyshade-rec-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(p);
  return p.string();
}

Frame make_frame(PixelFormat format, int w, int h, std::uint64_t seq, int bits = 8) {
  Frame f;
  f.camera_id = "test:cam";
  f.sequence = seq;
  f.format = format;
  f.width = w;
  f.height = h;
  f.bits_per_sample = bits;
  std::mt19937 rng(static_cast<unsigned>(seq * 7919 + static_cast<unsigned>(format)));
  if (format == PixelFormat::Mjpeg) {
    cv::Mat img(h, w, CV_8UC3);
    cv::randu(img, 0, 255);
    cv::imencode(".jpg", img, f.data);
  } else {
    f.data.resize(static_cast<std::size_t>(w) * h * bytes_per_pixel(format));
    if (bytes_per_pixel(format) == 2 && format != PixelFormat::Yuyv) {
      const std::uint32_t max = (1U << bits) - 1;
      for (std::size_t i = 0; i + 1 < f.data.size(); i += 2) {
        const auto v = static_cast<std::uint32_t>(rng() % (max + 1));
        f.data[i] = static_cast<std::uint8_t>(v & 0xFF);
        f.data[i + 1] = static_cast<std::uint8_t>(v >> 8);
      }
    } else {
      for (auto& b : f.data) b = static_cast<std::uint8_t>(rng());
    }
  }
  f.exposure_requested_s = 1.0 / 3.0 * 1e-3 * static_cast<double>(seq + 1);
  f.exposure_readback_s = f.exposure_requested_s * (1 + 1e-9);
  f.gain_db = 0.1 * static_cast<double>(seq);
  f.bracket_index = static_cast<int>(seq % 3);
  f.bracket_id = seq / 3;
  f.t.device_ns = 1'000'000'000LL * 5 + static_cast<std::int64_t>(seq) * 33'333'333;
  f.t.host_monotonic_ns = 77'000'000'000LL + static_cast<std::int64_t>(seq) * 33'333'333;
  f.t.wall_ns = 1'765'000'000'000'000'000LL + static_cast<std::int64_t>(seq) * 33'333'333;
  return f;
}

void expect_same(const Frame& a, const Frame& b) {
  EXPECT_EQ(a.sequence, b.sequence);
  EXPECT_EQ(a.format, b.format);
  EXPECT_EQ(a.width, b.width);
  EXPECT_EQ(a.height, b.height);
  EXPECT_EQ(a.bits_per_sample, b.bits_per_sample);
  EXPECT_EQ(a.exposure_requested_s, b.exposure_requested_s);  // exact: %.17g
  EXPECT_EQ(a.exposure_readback_s, b.exposure_readback_s);
  EXPECT_EQ(a.gain_db, b.gain_db);
  EXPECT_EQ(a.bracket_index, b.bracket_index);
  EXPECT_EQ(a.bracket_id, b.bracket_id);
  EXPECT_EQ(a.t.device_ns, b.t.device_ns);
  EXPECT_EQ(a.t.host_monotonic_ns, b.t.host_monotonic_ns);
  EXPECT_EQ(a.t.wall_ns, b.t.wall_ns);
  EXPECT_EQ(a.status, b.status);
  EXPECT_TRUE(a.data == b.data) << "pixel bytes differ, frame " << a.sequence;
}

std::vector<Frame> replay_all(const std::string& dir, ReplayOptions o = {}) {
  ReplaySource src(dir, o);
  src.start();
  std::vector<Frame> out;
  for (;;) {
    try {
      auto f = src.next(std::chrono::seconds(1));
      if (f) out.push_back(std::move(*f));
    } catch (const EndOfStream&) {
      break;
    }
  }
  return out;
}

SourceInfo info(const std::string& id) {
  SourceInfo i;
  i.camera_id = id;
  i.vendor = "skyshade";
  i.model = "test";
  i.serial = "0001";
  i.kind = "test";
  return i;
}

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  in.seekg(0, std::ios::end);
  const auto n = static_cast<std::size_t>(in.tellg());
  in.seekg(0);
  std::string s(n, '\0');
  in.read(s.data(), static_cast<std::streamsize>(n));
  return s;
}

std::size_t count_lines(const std::string& path) {
  std::ifstream in(path);
  std::size_t n = 0;
  std::string l;
  while (std::getline(in, l)) ++n;
  return n;
}

}  // namespace

TEST(Crc32c, KnownValueAndPathsAgree) {
  EXPECT_EQ(crc32c("123456789"), 0xE3069283U);
  EXPECT_EQ(crc32c_portable("123456789", 9), 0xE3069283U);
  EXPECT_EQ(crc32c("", 0), 0U);
  std::vector<std::uint8_t> data(10007);
  std::mt19937 rng(1);
  for (auto& b : data) b = static_cast<std::uint8_t>(rng());
  for (std::size_t n : {0UL, 1UL, 7UL, 8UL, 9UL, 63UL, 10007UL}) {
    EXPECT_EQ(crc32c(data.data(), n), crc32c_portable(data.data(), n)) << n;
  }
  // Continuation.
  EXPECT_EQ(crc32c(data.data() + 100, 900, crc32c(data.data(), 100)), crc32c(data.data(), 1000));
}

TEST(Recording, RoundTripEveryFormatBitIdenticalTwice) {
  const std::string dir = temp_dir("roundtrip");
  std::vector<Frame> sent;
  {
    Recorder rec(dir);
    const int cam = rec.add_camera(info("test:cam"), {{"exposure_us", "1000"}});
    std::uint64_t seq = 0;
    auto add = [&](Frame f) {
      sent.push_back(f);
      ASSERT_EQ(rec.push(cam, std::move(f)), PushResult::Queued);
    };
    add(make_frame(PixelFormat::Mono8, 64, 48, seq++));
    add(make_frame(PixelFormat::Mono16, 64, 48, seq++, 12));
    add(make_frame(PixelFormat::Mono16, 64, 48, seq++, 16));
    add(make_frame(PixelFormat::BayerRG8, 64, 48, seq++));
    add(make_frame(PixelFormat::BayerGB16, 64, 48, seq++, 10));
    add(make_frame(PixelFormat::Rgb8, 64, 48, seq++));
    add(make_frame(PixelFormat::Yuyv, 64, 48, seq++));
    add(make_frame(PixelFormat::Mjpeg, 64, 48, seq++));
    Frame odd = make_frame(PixelFormat::Mono8, 64, 48, seq++);
    odd.data.resize(1000);  // a short payload is kept as raw bytes
    odd.status = FrameStatus::Incomplete;
    add(odd);
    Frame empty = make_frame(PixelFormat::Mono8, 64, 48, seq++);
    empty.data.clear();
    empty.status = FrameStatus::Timeout;
    add(empty);
    Frame same_time = make_frame(PixelFormat::Mono8, 64, 48, seq++);
    same_time.t = sent.front().t;  // same t_ns as the first: a second file name, not an overwrite
    same_time.t.host_monotonic_ns = sent.back().t.host_monotonic_ns + 1;
    add(same_time);
    const RecorderStats st = rec.close();
    EXPECT_EQ(st.frames_written, sent.size());
    EXPECT_FALSE(st.stopped);
  }
  for (int run = 0; run < 2; ++run) {
    const auto got = replay_all(dir);
    ASSERT_EQ(got.size(), sent.size());
    for (std::size_t i = 0; i < sent.size(); ++i) {
      expect_same(sent[i], got[i]);
      EXPECT_EQ(got[i].camera_id, "test:cam");
    }
  }
  const RecordingIndex idx = read_recording_index(dir);
  EXPECT_TRUE(idx.closed);
  ASSERT_EQ(idx.cameras.size(), 1U);
  EXPECT_EQ(idx.cameras[0].settings.at("exposure_us"), "1000");
  EXPECT_EQ(idx.cameras[0].info.serial, "0001");
  EXPECT_TRUE(fs::exists(dir + "/cam0/data/" + idx.cameras[0].entries[0].file));
  EXPECT_EQ(fs::path(idx.cameras[0].entries[7].file).extension(), ".jpg");
  // The MJPEG file holds the camera's bytes exactly, and OpenCV decodes it.
  const std::string jpg = read_text(dir + "/cam0/data/" + idx.cameras[0].entries[7].file);
  const std::vector<std::uint8_t> bytes(jpg.begin(), jpg.end());
  EXPECT_EQ(bytes, sent[7].data);
  EXPECT_FALSE(cv::imdecode(bytes, cv::IMREAD_UNCHANGED).empty());
  // A 16-bit frame is a 16-bit PNG other tools read with the same values.
  cv::Mat png = cv::imread(dir + "/cam0/data/" + idx.cameras[0].entries[1].file, cv::IMREAD_UNCHANGED);
  ASSERT_EQ(png.depth(), CV_16U);
  EXPECT_EQ(png.at<std::uint16_t>(3, 5), sent[1].data[(3 * 64 + 5) * 2] | (sent[1].data[(3 * 64 + 5) * 2 + 1] << 8));
  EXPECT_NE(idx.cameras[0].entries[10].file, idx.cameras[0].entries[0].file);

  const CheckReport r = check_recording(dir);
  EXPECT_TRUE(r.ok());
  EXPECT_EQ(r.frames, sent.size());
  EXPECT_EQ(r.good_frames, sent.size() - 2);
  EXPECT_EQ(r.cameras[0].by_status.at("incomplete"), 1U);
  EXPECT_EQ(r.cameras[0].by_status.at("timeout"), 1U);
  fs::remove_all(dir);
}

TEST(Recording, TwoCamerasMergeByHostTime) {
  const std::string dir = temp_dir("twocams");
  {
    Recorder rec(dir);
    const int a = rec.add_camera(info("test:a"));
    const int b = rec.add_camera(info("test:b"));
    for (std::uint64_t s = 0; s < 5; ++s) {
      Frame fa = make_frame(PixelFormat::Mono8, 16, 8, s);
      Frame fb = make_frame(PixelFormat::Mono8, 16, 8, s);
      fb.t.host_monotonic_ns += 1000;  // b always just after a
      rec.push(b, fb);
      rec.push(a, fa);
    }
    rec.close();
  }
  const auto all = replay_all(dir);
  ASSERT_EQ(all.size(), 10U);
  for (std::size_t i = 0; i < all.size(); ++i) {
    EXPECT_EQ(all[i].camera_id, i % 2 == 0 ? "test:a" : "test:b");
    if (i > 0) {
      EXPECT_GE(all[i].t.host_monotonic_ns, all[i - 1].t.host_monotonic_ns);
    }
  }
  ReplayOptions only_b;
  only_b.camera = "cam1";
  EXPECT_EQ(replay_all(dir, only_b).size(), 5U);
  ReplayOptions bad;
  bad.camera = "cam7";
  EXPECT_THROW(ReplaySource(dir, bad), skyshade::InvalidArgument);
  fs::remove_all(dir);
}

TEST(Recording, RefusesExistingRecordingAndNewerVersions) {
  const std::string dir = temp_dir("refuse");
  { Recorder rec(dir); }
  EXPECT_THROW(Recorder rec2(dir), skyshade::IoError);
  EXPECT_TRUE(read_recording_index(dir).closed);
  std::ofstream(dir + "/session.json") << R"({"format":"skyshade-recording","version":99,"cameras":[]})";
  EXPECT_THROW(read_recording_index(dir), skyshade::ParseError);
  std::ofstream(dir + "/session.json") << "{ not json";
  EXPECT_THROW(read_recording_index(dir), skyshade::ParseError);
  EXPECT_THROW(read_recording_index(dir + "/nothing"), skyshade::IoError);
  RecorderOptions o;
  o.png_compression = 12;
  EXPECT_THROW(o.validate(), skyshade::InvalidArgument);
  fs::remove_all(dir);
}

// A child records as fast as it can and is SIGKILLed mid-stream. Everything indexed must replay
// intact and in order; a torn last line (what a power cut mid-append leaves; a SIGKILL between two
// write() calls cannot tear a line) is then appended by hand and must be ignored and reported.
TEST(Recording, SigkillMidWriteReplaysUpToLastCompleteFrame) {
  const std::string dir = temp_dir("sigkill");
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    try {
      RecorderOptions o;
      o.durability = Durability::Full;
      o.min_free_bytes = 0;
      Recorder rec(dir, o);
      const int cam = rec.add_camera(info("test:kill"));
      for (std::uint64_t s = 0;; ++s) {
        rec.push(cam, make_frame(PixelFormat::Mono16, 320, 240, s, 12));
        std::this_thread::sleep_for(std::chrono::microseconds(200));
      }
    } catch (...) {
    }
    ::_exit(3);
  }
  // Wait until at least 20 frames are indexed, then kill -9 while it keeps writing.
  const std::string index = dir + "/cam0/data.csv";
  for (int i = 0; i < 3000 && (!fs::exists(index) || count_lines(index) < 21); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  ::kill(child, SIGKILL);
  int status = 0;
  ::waitpid(child, &status, 0);
  ASSERT_TRUE(WIFSIGNALED(status));
  ASSERT_GE(count_lines(index), 21U);

  RecordingIndex idx = read_recording_index(dir);
  EXPECT_FALSE(idx.closed);
  const std::size_t n = idx.cameras[0].entries.size();
  ASSERT_GE(n, 20U);
  const auto got = replay_all(dir);
  ASSERT_EQ(got.size(), n);
  for (std::size_t i = 0; i < n; ++i) {
    EXPECT_EQ(got[i].sequence, i);
    EXPECT_EQ(got[i].status, FrameStatus::Good);
    EXPECT_TRUE(got[i].data == make_frame(PixelFormat::Mono16, 320, 240, i, 12).data) << i;
  }
  CheckReport r = check_recording(dir);
  EXPECT_TRUE(r.ok());
  EXPECT_EQ(r.frames, n);
  EXPECT_EQ(r.good_frames, n);
  EXPECT_FALSE(r.closed);

  // Power cut mid-append: half a line at the end.
  {
    std::ofstream out(index, std::ios::app | std::ios::binary);
    out << "1765000000000000000,1765000000000000000.png,99,Mono16,320,2";
  }
  idx = read_recording_index(dir);
  EXPECT_TRUE(idx.cameras[0].torn_tail);
  EXPECT_NE(idx.cameras[0].torn_tail_text.find("cut mid-append"), std::string::npos);
  EXPECT_EQ(idx.cameras[0].entries.size(), n);
  r = check_recording(dir);
  EXPECT_TRUE(r.ok());
  EXPECT_TRUE(r.cameras[0].torn_tail);
  EXPECT_EQ(replay_all(dir).size(), n);
  ReplaySource src(dir);
  EXPECT_EQ(src.report().torn_tails.size(), 1U);
  fs::remove_all(dir);
}

namespace {
// A tmpfs of `bytes` at dir, or false when mounting is not allowed here.
bool mount_tmpfs(const std::string& dir, std::size_t bytes) {
  fs::create_directories(dir);
  const std::string opts = "size=" + std::to_string(bytes);
  return ::mount("tmpfs", dir.c_str(), "tmpfs", 0, opts.c_str()) == 0;
}

// Fills the file system at dir to its last page (a file of pages until a write fails).
void fill_disk(const std::string& dir) {
  std::ofstream filler(dir + "/filler", std::ios::binary);
  const std::vector<char> page(4096, 'x');
  while (filler.write(page.data(), static_cast<std::streamsize>(page.size())) && filler.flush()) {
  }
}
}  // namespace

TEST(Recording, DiskSpaceGuardOnARealSmallTmpfs) {
  const std::string mnt = temp_dir("tmpfs-guard");
  if (!mount_tmpfs(mnt, 3 << 20)) GTEST_SKIP() << "cannot mount tmpfs here: " << std::strerror(errno);
  RecorderStats st;
  {
    RecorderOptions o;
    o.png_compression = 0;        // incompressible anyway: random pixels
    o.min_free_bytes = 1 << 20;   // keep 1 MiB free
    o.push_wait = std::chrono::seconds(5);
    Recorder rec(mnt + "/rec", o);
    const int cam = rec.add_camera(info("test:guard"));
    for (std::uint64_t s = 0; s < 60; ++s) rec.push(cam, make_frame(PixelFormat::Mono8, 256, 256, s));
    st = rec.close();
  }
  // 60 incompressible 64 KiB frames (3.9 MB) on 3 MiB with 1 MiB kept free: about 30 fit.
  EXPECT_TRUE(st.stopped);
  EXPECT_NE(st.stop_reason.find("disk space guard"), std::string::npos) << st.stop_reason;
  EXPECT_GT(st.frames_written, 20U);
  EXPECT_LT(st.frames_written, 33U);
  EXPECT_EQ(st.frames_written + st.dropped_stopped, 60U);
  const CheckReport r = check_recording(mnt + "/rec");
  EXPECT_TRUE(r.ok());
  EXPECT_EQ(r.frames, st.frames_written);
  EXPECT_EQ(read_recording_index(mnt + "/rec").stop_reason, st.stop_reason);
  EXPECT_EQ(replay_all(mnt + "/rec").size(), st.frames_written);
  ::umount(mnt.c_str());
  fs::remove_all(mnt);
}

TEST(Recording, KernelEnospcOnARealSmallTmpfsWithoutGuard) {
  const std::string mnt = temp_dir("tmpfs-enospc");
  if (!mount_tmpfs(mnt, 2 << 20)) GTEST_SKIP() << "cannot mount tmpfs here: " << std::strerror(errno);
  RecorderStats st;
  {
    RecorderOptions o;
    o.png_compression = 0;
    o.min_free_bytes = 0;  // no guard (the probe says "plenty"): the kernel's ENOSPC stops it
    o.free_bytes_fn = [](const std::string&) { return UINT64_MAX; };
    o.push_wait = std::chrono::seconds(5);
    Recorder rec(mnt + "/rec", o);
    const int cam = rec.add_camera(info("test:enospc"));
    for (std::uint64_t s = 0; s < 40; ++s) rec.push(cam, make_frame(PixelFormat::Mono8, 256, 256, s));
    st = rec.close();
  }
  EXPECT_TRUE(st.stopped);
  EXPECT_NE(st.stop_reason.find("No space left"), std::string::npos) << st.stop_reason;
  EXPECT_GT(st.frames_written, 5U);
  const CheckReport r = check_recording(mnt + "/rec");
  EXPECT_TRUE(r.ok());
  EXPECT_EQ(r.frames, st.frames_written);
  EXPECT_EQ(r.cameras[0].orphan_files, 0U);  // the failed temp file was removed
  EXPECT_EQ(st.unindexed_removed, 0U);       // every frame written got its line (the reserve)
  ::umount(mnt.c_str());
  fs::remove_all(mnt);
}

// The index reserve (RecorderOptions::index_reserve_bytes) on a disk that is already full: index
// lines still go into the space allocated past the index's end, so no frame that was written is
// ever lost for want of its line; when the reserve cannot be renewed the recorder stops before
// writing a frame it could not index. Frames without pixels make the index grow on its own.
TEST(Recording, AFullDiskStillIndexesWhatTheReserveHolds) {
  for (const bool reserve : {true, false}) {
    SCOPED_TRACE(reserve ? "with the reserve" : "without");
    const std::string mnt = temp_dir(reserve ? "tmpfs-reserve" : "tmpfs-noreserve");
    if (!mount_tmpfs(mnt, 1 << 20)) GTEST_SKIP() << "cannot mount tmpfs here: " << std::strerror(errno);
    RecorderStats st;
    {
      RecorderOptions o;
      o.min_free_bytes = 0;
      o.free_bytes_fn = [](const std::string&) { return UINT64_MAX; };
      o.push_wait = std::chrono::seconds(5);
      if (!reserve) o.index_reserve_bytes = 0;
      Recorder rec(mnt + "/rec", o);
      const int cam = rec.add_camera(info("test:reserve"));
      fill_disk(mnt);
      for (std::uint64_t s = 0; s < 400; ++s) {
        Frame f = make_frame(PixelFormat::Mono8, 16, 16, s);
        f.status = FrameStatus::Incomplete;
        f.data.clear();
        rec.push(cam, std::move(f));
      }
      st = rec.close();
    }
    EXPECT_TRUE(st.stopped);
    EXPECT_EQ(st.frames_written + st.dropped_stopped, 400U);
    EXPECT_EQ(st.unindexed_removed, 0U);
    if (reserve) {
      // 64 KiB of ~200-byte lines; it stops once fewer than a batch's worth of bytes is left.
      EXPECT_NE(st.stop_reason.find("no room left to index"), std::string::npos) << st.stop_reason;
      EXPECT_GT(st.frames_written, 250U);
    } else {
      // Only the index's first page (allocated with its header) holds lines.
      EXPECT_NE(st.stop_reason.find("disk full appending"), std::string::npos) << st.stop_reason;
      EXPECT_LT(st.frames_written, 25U);
    }
    const CheckReport r = check_recording(mnt + "/rec");
    EXPECT_TRUE(r.ok());
    EXPECT_EQ(r.frames, st.frames_written);
    EXPECT_FALSE(r.cameras[0].torn_tail);
    // close() gave the unused reserve back.
    struct stat sb {};
    ASSERT_EQ(::stat((mnt + "/rec/cam0/data.csv").c_str(), &sb), 0);
    EXPECT_LE(static_cast<std::uint64_t>(sb.st_blocks) * 512, static_cast<std::uint64_t>(sb.st_size) + 4096);
    ::umount(mnt.c_str());
    fs::remove_all(mnt);
  }
}

// A camera added on a disk too full for its index (and its reserve) is refused with the path.
TEST(Recording, AddingACameraOnAFullDiskIsRefused) {
  const std::string mnt = temp_dir("tmpfs-full");
  if (!mount_tmpfs(mnt, 1 << 20)) GTEST_SKIP() << "cannot mount tmpfs here: " << std::strerror(errno);
  {
    RecorderOptions o;
    o.min_free_bytes = 0;
    Recorder rec(mnt + "/rec", o);
    fill_disk(mnt);
    try {
      rec.add_camera(info("test:full"));
      ADD_FAILURE() << "a camera was added on a full disk";
    } catch (const skyshade::IoError& e) {
      EXPECT_NE(std::string(e.what()).find("cam0"), std::string::npos) << e.what();
    }
  }
  ::umount(mnt.c_str());
  fs::remove_all(mnt);
}

TEST(RecorderOptions, AnIndexReserveSmallerThanFourBatchesIsRefused) {
  RecorderOptions o;
  o.index_reserve_bytes = 1000;
  try {
    o.validate();
    FAIL() << "accepted";
  } catch (const skyshade::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("index_reserve_bytes 1000"), std::string::npos) << e.what();
  }
  o.index_reserve_bytes = 0;
  EXPECT_NO_THROW(o.validate());
}

TEST(Recording, EnospcThroughTheWriteSeam) {
  const std::string dir = temp_dir("seam");
  std::atomic<std::size_t> budget{300'000};
  RecorderOptions o;
  o.min_free_bytes = 0;
  o.png_compression = 0;
  o.push_wait = std::chrono::seconds(5);
  // The disk fills on a frame file while 8 KB remain, so the index lines of the frames already
  // written still fit. (Were a batch's lines not to fit, the recorder rightly drops the whole
  // batch, files and all: how many frames survive would then depend on how the writer happened
  // to batch them, 1 to 16 at a time, and the count below would be a race.)
  o.write_fn = [&](int fd, const void* p, std::size_t n) -> long {
    const std::size_t reserve = n > 4096 ? 8192 : 0;
    if (budget.load() < n + reserve) {
      errno = ENOSPC;
      return -1;
    }
    budget -= n;
    return ::write(fd, p, n);
  };
  RecorderStats st;
  {
    Recorder rec(dir, o);
    const int cam = rec.add_camera(info("test:seam"));
    for (std::uint64_t s = 0; s < 20; ++s) rec.push(cam, make_frame(PixelFormat::Mono8, 128, 128, s));
    st = rec.close();
  }
  EXPECT_TRUE(st.stopped);
  EXPECT_NE(st.stop_reason.find("disk full"), std::string::npos) << st.stop_reason;
  EXPECT_GT(st.frames_written, 5U);
  EXPECT_LT(st.frames_written, 20U);
  EXPECT_EQ(check_recording(dir).frames, st.frames_written);
  EXPECT_TRUE(check_recording(dir).ok());
  EXPECT_EQ(check_recording(dir).cameras[0].orphan_files, 0U);
  // The guard through its seam: it stops before writing anything once space is short.
  const std::string dir2 = temp_dir("seam-guard");
  RecorderOptions g;
  g.free_bytes_fn = [](const std::string&) -> std::uint64_t { return 100 << 20; };
  g.min_free_bytes = 200 << 20;
  {
    Recorder rec(dir2, g);
    const int cam = rec.add_camera(info("test:guard"));
    rec.push(cam, make_frame(PixelFormat::Mono8, 16, 16, 0));
    st = rec.close();
  }
  EXPECT_TRUE(st.stopped);
  EXPECT_EQ(st.frames_written, 0U);
  EXPECT_NE(st.stop_reason.find("100 MiB free"), std::string::npos) << st.stop_reason;
  fs::remove_all(dir);
  fs::remove_all(dir2);
}

TEST(Recording, QueueOverflowDropsAndCountsNeverBlocks) {
  const std::string dir = temp_dir("overflow");
  RecorderOptions o;
  o.queue_frames = 2;
  o.min_free_bytes = 0;
  o.durability = Durability::Kernel;
  std::atomic<bool> release{false};
  o.write_fn = [&](int fd, const void* p, std::size_t n) -> long {
    while (!release.load()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    return ::write(fd, p, n);
  };
  Recorder rec(dir, o);
  const int cam = rec.add_camera(info("test:overflow"));
  std::uint64_t queued = 0;
  std::uint64_t dropped = 0;
  for (std::uint64_t s = 0; s < 50; ++s) {
    const PushResult r = rec.push(cam, make_frame(PixelFormat::Mono8, 16, 16, s));
    (r == PushResult::Queued ? queued : dropped) += 1;
  }
  release = true;
  const RecorderStats st = rec.close();
  EXPECT_GT(dropped, 40U);  // writer holds 1 batch, queue holds 2
  EXPECT_EQ(st.dropped_queue_full, dropped);
  EXPECT_EQ(st.frames_written, queued);
  EXPECT_LE(st.queue_high_water, 2U);
  fs::remove_all(dir);
}

TEST(Recording, CorruptAndMissingFramesAreDamagedNeverGood) {
  const std::string dir = temp_dir("corrupt");
  std::vector<Frame> sent;
  {
    Recorder rec(dir);
    const int cam = rec.add_camera(info("test:corrupt"));
    for (std::uint64_t s = 0; s < 6; ++s) {
      sent.push_back(make_frame(s == 3 ? PixelFormat::Mjpeg : PixelFormat::Mono16, 64, 32, s, 12));
      rec.push(cam, sent.back());
    }
    rec.close();
  }
  const RecordingIndex idx = read_recording_index(dir);
  const auto& e = idx.cameras[0].entries;
  // Frame 1: one pixel changed in a valid PNG (re-encoded, so it decodes but fails its CRC).
  {
    Frame f = sent[1];
    f.data[10] ^= 0x01;
    cv::Mat m(32, 64, CV_16UC1, f.data.data());
    cv::imwrite(dir + "/cam0/data/" + e[1].file, m);
  }
  // Frame 3 (MJPEG): one byte flipped in place.
  {
    std::fstream io(dir + "/cam0/data/" + e[3].file, std::ios::in | std::ios::out | std::ios::binary);
    io.seekp(200);
    io.put('\x5a');
  }
  // Frame 4: gone.
  fs::remove(dir + "/cam0/data/" + e[4].file);
  // Frame 5: garbage instead of a PNG.
  std::ofstream(dir + "/cam0/data/" + e[5].file, std::ios::binary | std::ios::trunc) << "not a png";

  const CheckReport r = check_recording(dir);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.frames, 6U);
  EXPECT_EQ(r.damaged, 4U);
  EXPECT_EQ(r.good_frames, 2U);
  ASSERT_EQ(r.damage.size(), 4U);
  EXPECT_EQ(r.damage[0].file, e[1].file);
  EXPECT_NE(r.damage[0].why.find("checksum mismatch"), std::string::npos) << r.damage[0].why;
  EXPECT_NE(r.damage[1].why.find("checksum mismatch"), std::string::npos) << r.damage[1].why;
  EXPECT_NE(r.damage[2].why.find("missing"), std::string::npos) << r.damage[2].why;
  EXPECT_NE(r.damage[3].why.find("unreadable"), std::string::npos) << r.damage[3].why;

  const auto delivered = replay_all(dir);
  ASSERT_EQ(delivered.size(), 6U);
  for (std::size_t i = 0; i < 6; ++i) {
    if (i == 0 || i == 2) {
      expect_same(sent[i], delivered[i]);
    } else {
      EXPECT_EQ(delivered[i].status, FrameStatus::Corrupt) << i;
      EXPECT_TRUE(delivered[i].data.empty()) << i;
      EXPECT_EQ(delivered[i].sequence, i);
    }
  }
  ReplayOptions skip;
  skip.on_damage = ReplayDamage::Skip;
  ReplaySource src(dir, skip);
  src.start();
  std::vector<std::uint64_t> seqs;
  try {
    for (;;)
      if (auto f = src.next(std::chrono::seconds(1))) seqs.push_back(f->sequence);
  } catch (const EndOfStream&) {
  }
  EXPECT_EQ(seqs, (std::vector<std::uint64_t>{0, 2}));
  EXPECT_EQ(src.report().skipped, 4U);
  EXPECT_EQ(src.report().damaged, 4U);
  EXPECT_EQ(src.stats().frames_corrupt, 4U);
  EXPECT_EQ(src.stats().frames_good, 2U);
  fs::remove_all(dir);
}

TEST(Recording, AFramePathThatIsADirectoryOrFifoIsDamagedNotAnException) {
  // Issue 28: std::ifstream's read threw std::ios_base::failure on a directory (exit 70), and
  // a FIFO would have blocked the check forever.
  const std::string dir = temp_dir("frame-dir");
  {
    Recorder rec(dir);
    const int cam = rec.add_camera(info("test:frame-dir"));
    for (std::uint64_t s = 0; s < 3; ++s) rec.push(cam, make_frame(PixelFormat::Mono16, 64, 32, s, 12));
    rec.close();
  }
  const RecordingIndex idx = read_recording_index(dir);
  const auto& e = idx.cameras[0].entries;
  const std::string as_dir = dir + "/cam0/data/" + e[1].file, as_fifo = dir + "/cam0/data/" + e[2].file;
  fs::remove(as_dir);
  fs::create_directory(as_dir);
  fs::remove(as_fifo);
  ASSERT_EQ(::mkfifo(as_fifo.c_str(), 0600), 0);
  const CheckReport r = check_recording(dir);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.damaged, 2U);
  ASSERT_EQ(r.damage.size(), 2U);
  EXPECT_NE(r.damage[0].why.find("is a directory"), std::string::npos) << r.damage[0].why;
  EXPECT_NE(r.damage[1].why.find("is a FIFO"), std::string::npos) << r.damage[1].why;
  fs::remove_all(dir);
}

TEST(Recording, TruncatedAndDamagedIndex) {
  const std::string dir = temp_dir("truncate");
  {
    Recorder rec(dir);
    const int cam = rec.add_camera(info("test:trunc"));
    for (std::uint64_t s = 0; s < 8; ++s) rec.push(cam, make_frame(PixelFormat::Mono8, 32, 16, s));
    rec.close();
  }
  const std::string index = dir + "/cam0/data.csv";
  const auto size = fs::file_size(index);
  fs::resize_file(index, size - 20);  // cut inside the last line
  RecordingIndex idx = read_recording_index(dir);
  EXPECT_TRUE(idx.cameras[0].torn_tail);
  EXPECT_EQ(idx.cameras[0].entries.size(), 7U);
  CheckReport r = check_recording(dir);
  EXPECT_TRUE(r.ok());
  EXPECT_EQ(r.frames, 7U);
  EXPECT_EQ(r.cameras[0].orphan_files, 1U);  // the 8th frame's file, no longer indexed
  EXPECT_EQ(replay_all(dir).size(), 7U);

  // A digit changed in a middle line: its line checksum catches it; that frame is damage.
  std::string text = read_text(index);
  const std::size_t line3 = [&] {
    std::size_t p = 0;
    for (int k = 0; k < 3; ++k) p = text.find('\n', p) + 1;
    return p;
  }();
  text[line3 + 30] = text[line3 + 30] == '1' ? '2' : '1';
  std::ofstream(index, std::ios::trunc) << text;
  idx = read_recording_index(dir);
  ASSERT_EQ(idx.cameras[0].bad_lines.size(), 1U);
  EXPECT_NE(idx.cameras[0].bad_lines[0].find("line checksum mismatch"), std::string::npos);
  r = check_recording(dir);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.damaged, 1U);
  EXPECT_EQ(r.frames, 6U);
  const auto got = replay_all(dir);
  EXPECT_EQ(got.size(), 6U);
  fs::remove_all(dir);
}

TEST(Recording, GapsAndReorderingAreReported) {
  const std::string dir = temp_dir("gaps");
  {
    Recorder rec(dir);
    const int cam = rec.add_camera(info("test:gaps"));
    for (std::uint64_t s : {0, 1, 2, 5, 6, 7, 10}) {
      Frame f = make_frame(PixelFormat::Mono8, 8, 8, s);
      if (s == 6) f.t.host_monotonic_ns -= 100'000'000;  // goes back before frame 5
      rec.push(cam, std::move(f));
    }
    rec.close();
  }
  const CheckReport r = check_recording(dir);
  EXPECT_TRUE(r.ok());
  EXPECT_EQ(r.cameras[0].sequence_gaps, 4U);
  EXPECT_EQ(r.cameras[0].gap_events, 2U);
  EXPECT_EQ(r.cameras[0].reorders, 1U);
  ReplaySource src(dir);
  src.start();
  std::vector<std::uint64_t> seqs;
  try {
    for (;;)
      if (auto f = src.next(std::chrono::seconds(1))) seqs.push_back(f->sequence);
  } catch (const EndOfStream&) {
  }
  EXPECT_EQ(seqs, (std::vector<std::uint64_t>{0, 1, 2, 5, 6, 7, 10}));  // recording order kept
  EXPECT_EQ(src.report().sequence_gaps, 4U);
  EXPECT_EQ(src.report().reorders, 1U);
  EXPECT_EQ(src.stats().sequence_gaps, 4U);
  bool saw_gap = false;
  for (const auto& e : src.report().events) saw_gap |= e.what.find("sequence 2 -> 5") != std::string::npos;
  EXPECT_TRUE(saw_gap);
  fs::remove_all(dir);
}

TEST(Replay, RealTimePacingFollowsTheRecordedClock) {
  const std::string dir = temp_dir("pacing");
  {
    Recorder rec(dir);
    const int cam = rec.add_camera(info("test:pace"));
    for (std::uint64_t s = 0; s < 4; ++s) {
      Frame f = make_frame(PixelFormat::Mono8, 8, 8, s);
      f.t.host_monotonic_ns = 1'000'000'000 + static_cast<std::int64_t>(s) * 40'000'000;  // 40 ms
      rec.push(cam, std::move(f));
    }
    rec.close();
  }
  ReplayOptions o;
  o.pacing = ReplayPacing::RealTime;
  o.speed = 2.0;
  ReplaySource src(dir, o);
  src.start();
  const std::int64_t t0 = monotonic_now_ns();
  int got = 0;
  int empty = 0;
  try {
    for (;;) {
      // A 1 ms timeout is shorter than the 20 ms between frames at speed 2: some calls come back
      // empty, none early.
      auto f = src.next(std::chrono::milliseconds(1));
      if (f) {
        ++got;
        EXPECT_EQ(src.virtual_now_ns(), f->t.host_monotonic_ns);
      } else {
        ++empty;
      }
    }
  } catch (const EndOfStream&) {
  }
  const std::int64_t elapsed = monotonic_now_ns() - t0;
  EXPECT_EQ(got, 4);
  EXPECT_GT(empty, 0);
  EXPECT_GE(elapsed, 60'000'000);  // 3 intervals of 40 ms at speed 2: at least 60 ms
  ReplayOptions bad;
  bad.speed = 0;
  EXPECT_THROW(ReplaySource(dir, bad), skyshade::InvalidArgument);
  fs::remove_all(dir);
}

// ---- Issue 28: "silent nonsense" the check called OK -------------------------------------------

namespace {

// A closed recording of `cameras` cameras with `frames` Mono16 frames each.
std::string small_recording(const std::string& name, int cameras, std::uint64_t frames) {
  const std::string dir = temp_dir(name);
  Recorder rec(dir);
  for (int c = 0; c < cameras; ++c) {
    const int cam = rec.add_camera(info("test:" + name + std::to_string(c)));
    for (std::uint64_t s = 0; s < frames; ++s) rec.push(cam, make_frame(PixelFormat::Mono16, 16, 8, s, 12));
  }
  rec.close();
  return dir;
}

std::vector<std::string> index_lines(const std::string& path) {
  std::vector<std::string> out;
  std::ifstream in(path);
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

void write_lines(const std::string& path, const std::vector<std::string>& lines) {
  std::ofstream out(path, std::ios::trunc | std::ios::binary);
  for (const auto& l : lines) out << l << "\n";
}

// The index line with field k replaced and its line checksum recomputed: a line as a recorder
// that wrote these values would have written it (the checksum holds; the values must not pass).
std::string with_field(const std::string& line, std::size_t k, const std::string& value) {
  std::vector<std::string> f;
  std::size_t start = 0;
  for (std::size_t p; (p = line.find(',', start)) != std::string::npos; start = p + 1) f.push_back(line.substr(start, p - start));
  f.push_back(line.substr(start));
  f.at(k) = value;
  std::string body;
  for (std::size_t i = 0; i + 1 < f.size(); ++i) body += f[i] + ",";
  char crc[16];
  std::snprintf(crc, sizeof crc, "%08x", static_cast<unsigned>(crc32c(body)));
  return body + crc;
}

bool any_contains(const std::vector<std::string>& v, const std::string& text) {
  for (const auto& s : v)
    if (s.find(text) != std::string::npos) return true;
  return false;
}

}  // namespace

TEST(Recording, AnIndexMissingEmptyOrADirectoryIsDamageAndTheOtherCamerasAreStillChecked) {
  for (const std::string how : {"missing", "empty", "directory"}) {
    const std::string dir = small_recording("noindex-" + how, 2, 4);
    const std::string index = dir + "/cam0/data.csv";
    fs::remove(index);
    if (how == "empty") std::ofstream(index).close();
    if (how == "directory") fs::create_directory(index);
    const CheckReport r = check_recording(dir);
    EXPECT_FALSE(r.ok()) << how;
    ASSERT_EQ(r.cameras.size(), 2U);
    ASSERT_EQ(r.cameras[0].problems.size(), 1U) << how;
    const std::string& p = r.cameras[0].problems[0];
    EXPECT_NE(p.find("data.csv"), std::string::npos) << p;
    EXPECT_NE(p.find(how == "directory" ? "is a directory" : how), std::string::npos) << p;
    EXPECT_NE(p.find("4 files in cam0/data/ not checked"), std::string::npos) << p;
    EXPECT_EQ(r.cameras[1].good_frames, 4U) << "cam1 is still checked";
    EXPECT_EQ(r.damaged, 1U);
    fs::remove_all(dir);
  }
}

TEST(Recording, NoCameraAMissingCameraFolderOrOneListedTwiceIsDamage) {
  {
    const std::string dir = temp_dir("nocamera");
    { Recorder rec(dir); }
    const CheckReport r = check_recording(dir);
    EXPECT_FALSE(r.ok());
    EXPECT_TRUE(any_contains(r.problems, "'cameras' is empty")) << testing::PrintToString(r.problems);
    fs::remove_all(dir);
  }
  {
    const std::string dir = small_recording("nofolder", 2, 3);
    fs::remove_all(dir + "/cam1");
    const CheckReport r = check_recording(dir);
    EXPECT_FALSE(r.ok());
    ASSERT_EQ(r.cameras.size(), 2U);
    EXPECT_TRUE(any_contains(r.cameras[1].problems, "cam1/: missing")) << testing::PrintToString(r.cameras[1].problems);
    EXPECT_EQ(r.cameras[0].good_frames, 3U);
    fs::remove_all(dir);
  }
  {
    // session.json lists cam0 twice (and no longer cam1): damage; cam0 is read once; cam1's
    // folder is a warning (not listed, not checked), not damage.
    const std::string dir = small_recording("twice", 2, 3);
    std::string s = read_text(dir + "/session.json");
    for (std::size_t p; (p = s.find("\"cam1\"")) != std::string::npos;) s.replace(p, 6, "\"cam0\"");
    std::ofstream(dir + "/session.json", std::ios::trunc) << s;
    const RecordingIndex idx = read_recording_index(dir);
    EXPECT_EQ(idx.cameras.size(), 1U);
    const CheckReport r = check_recording(dir);
    EXPECT_FALSE(r.ok());
    EXPECT_TRUE(any_contains(r.problems, "lists 'cam0' again")) << testing::PrintToString(r.problems);
    EXPECT_TRUE(any_contains(r.warnings, "cam1/: a camera folder session.json does not list"))
        << testing::PrintToString(r.warnings);
    EXPECT_EQ(r.frames, 3U);
    fs::remove_all(dir);
  }
}

TEST(Recording, DuplicatedIndexLinesAreDamage) {
  const std::string dir = small_recording("dup", 1, 5);
  const std::string index = dir + "/cam0/data.csv";
  std::vector<std::string> lines = index_lines(index);
  ASSERT_EQ(lines.size(), 6U);
  const std::string frame1 = lines[2], frame2 = lines[3];
  lines.push_back(frame1);                  // frame 1 again at the end
  lines.insert(lines.begin() + 4, frame2);  // frame 2 twice in a row
  write_lines(index, lines);
  const CheckReport r = check_recording(dir);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.cameras[0].duplicates, 2U);
  EXPECT_EQ(r.damaged, 2U);
  EXPECT_EQ(r.good_frames, 5U);
  ASSERT_EQ(r.damage.size(), 2U);
  EXPECT_EQ(r.damage[0].line, 5U);
  EXPECT_NE(r.damage[0].why.find("the frame of line 4 again"), std::string::npos) << r.damage[0].why;
  EXPECT_EQ(r.damage[1].line, 8U);
  EXPECT_NE(r.damage[1].why.find("the frame of line 3 again"), std::string::npos) << r.damage[1].why;
  fs::remove_all(dir);
}

TEST(Recording, ImpossibleValuesInAnIndexLineAreDamageEachReported) {
  const std::string dir = small_recording("values", 1, 12);
  const std::string index = dir + "/cam0/data.csv";
  std::vector<std::string> lines = index_lines(index);
  ASSERT_EQ(lines.size(), 13U);
  // Fields: 0 t_ns, 6 bits_per_sample, 7/8 exposures, 9 gain, 10 bracket_index, 12 device_ns,
  // 13 host_monotonic_ns, 14 wall_ns.
  const std::vector<std::pair<std::size_t, std::string>> edits = {
      {7, "nan"}, {8, "-0.001"}, {7, "inf"}, {6, "99"}, {6, "0"}, {13, "-5"}, {12, "-1"}, {9, "nan"}, {0, "17"},
  };
  for (std::size_t i = 0; i < edits.size(); ++i) lines[1 + i] = with_field(lines[1 + i], edits[i].first, edits[i].second);
  // A bracketed frame without an exposure, on the last line: not a torn tail (its checksum holds).
  lines[12] = with_field(with_field(lines[12], 7, "0"), 8, "0");
  write_lines(index, lines);
  const RecordingIndex idx = read_recording_index(dir);
  EXPECT_FALSE(idx.cameras[0].torn_tail);
  const auto& bad = idx.cameras[0].bad_lines;
  ASSERT_EQ(bad.size(), edits.size() + 1) << testing::PrintToString(bad);
  for (const char* what : {"data.csv:2: exposure_requested_s nan", "data.csv:3: exposure_readback_s -0.001",
                           "data.csv:4: exposure_requested_s inf", "data.csv:5: bits_per_sample 99 (must be 1..16",
                           "data.csv:6: bits_per_sample 0", "data.csv:7: host_monotonic_ns -5", "data.csv:8: device_ns -1",
                           "data.csv:9: gain_db nan", "data.csv:10: t_ns 17 is not the frame's wall_ns",
                           "data.csv:13: exposure 0 s in bracket"})
    EXPECT_TRUE(any_contains(bad, what)) << what << "\n" << testing::PrintToString(bad);
  const CheckReport r = check_recording(dir);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.damaged, edits.size() + 1);
  EXPECT_EQ(r.good_frames, 2U);
  // 8-bit formats hold at most 8 significant bits.
  lines = index_lines(index);
  lines[11] = with_field(with_field(lines[11], 3, "Mono8"), 6, "12");
  write_lines(index, lines);
  EXPECT_TRUE(any_contains(read_recording_index(dir).cameras[0].bad_lines, "bits_per_sample 12 (must be 1..8 for Mono8)"));
  fs::remove_all(dir);
}

// Issue 28: a 1 GB index of blank lines kept a message per line (~80 bytes each: 80 GB).
// The first kMaxBadLinesListed are kept, the rest counted; the damage count has them all.
TEST(Recording, BadLinesBeyondTheListedAreCountedNotKept) {
  const std::string dir = small_recording("manybad", 1, 2);
  const std::string index = dir + "/cam0/data.csv";
  std::vector<std::string> lines = index_lines(index);
  lines.insert(lines.begin() + 2, kMaxBadLinesListed + 500, "");
  write_lines(index, lines);
  const CheckReport r = check_recording(dir);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.good_frames, 2U);
  EXPECT_EQ(r.cameras[0].bad_lines.size(), kMaxBadLinesListed);
  EXPECT_EQ(r.cameras[0].bad_lines_not_listed, 500U);
  EXPECT_EQ(r.damaged, kMaxBadLinesListed + 500);
  EXPECT_TRUE(std::any_of(r.damage.begin(), r.damage.end(),
                          [](const DamagedFrame& d) { return d.why.find("500 more bad lines, not listed") != std::string::npos; }));
  fs::remove_all(dir);
}

TEST(Recording, HeaderEmptyAndCommentLinesInTheMiddleAreDamage) {
  const std::string dir = small_recording("midlines", 1, 4);
  const std::string index = dir + "/cam0/data.csv";
  std::vector<std::string> lines = index_lines(index);
  const std::string header = lines[0];
  lines.insert(lines.begin() + 2, "");
  lines.insert(lines.begin() + 4, header);  // the header again
  write_lines(index, lines);
  CheckReport r = check_recording(dir);
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.good_frames, 4U);
  EXPECT_TRUE(any_contains(r.cameras[0].bad_lines, "data.csv:3: empty line")) << testing::PrintToString(r.cameras[0].bad_lines);
  EXPECT_TRUE(any_contains(r.cameras[0].bad_lines, "data.csv:5: a '#' line after the header"));
  lines = index_lines(dir + "/cam0/data.csv");
  lines.erase(lines.begin(), lines.begin() + 1);
  write_lines(index, lines);
  r = check_recording(dir);
  EXPECT_TRUE(any_contains(r.cameras[0].bad_lines, "data.csv:1: no header line"));
  fs::remove_all(dir);
}
