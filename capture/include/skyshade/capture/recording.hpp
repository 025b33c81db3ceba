#pragma once
// Crash-safe recording of frames to a versioned directory format, and reading it back.
// docs/CAPTURE.md ("Recording format") is the specification; in short:
//   DIR/session.json            format "skyshade-recording", version, cameras, settings, clocks
//   DIR/<cam>/data.csv          append-only index, one line per frame, every Frame field, the
//                               CRC-32C of the pixel bytes and of the line itself
//   DIR/<cam>/data/<t_ns>.png   8- or 16-bit PNG (uncompressed formats), .jpg = original MJPEG
//                               bytes, .bin = raw bytes of a frame whose size does not match
// A frame file is written to a temporary name, fsync'd, renamed, the directory fsync'd, and only
// then is its index line appended: every indexed frame is durable, and a session cut by SIGKILL or
// power loss reads back up to its last complete index line (a torn last line is reported).
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "skyshade/capture/frame.hpp"

namespace skyshade::capture {

inline constexpr const char* kRecordingFormat = "skyshade-recording";
inline constexpr int kRecordingVersion = 1;

enum class Durability : std::uint8_t {
  Full,    // fsync each frame file, the data directory and the index (survives power loss)
  Kernel,  // no fsync: every completed write() is in the page cache (survives SIGKILL only)
};

struct RecorderOptions {
  Durability durability = Durability::Full;
  int png_compression = 1;                          // zlib level 0..9 (1: fast, still lossless)
  std::size_t queue_frames = 64;                    // bounded queue between capture and disk
  std::size_t queue_bytes = std::size_t{1} << 29;   // and its byte budget (512 MiB)
  // How long push() may wait for room before dropping the frame (0: never wait).
  std::chrono::nanoseconds push_wait{0};
  // Stop cleanly when writing a frame would leave less than this free on the file system.
  std::uint64_t min_free_bytes = std::uint64_t{256} << 20;  // 256 MiB
  // Space kept allocated past the end of each camera's index (fallocate, KEEP_SIZE), so that a
  // disk that fills up on frame files can still index every frame already written; renewed when
  // half is used; released at close(). 0: none (then a batch whose lines no longer fit loses
  // its frames). File systems without fallocate behave as 0.
  std::uint64_t index_reserve_bytes = std::uint64_t{64} << 10;  // 64 KiB: ~500 index lines
  // Injection points for tests (empty, the default: the real system calls). write_fn replaces
  // ::write for frame and index files (e.g. to inject ENOSPC); it must behave like write(2):
  // bytes written or -1 with errno set.
  std::function<long(int fd, const void* data, std::size_t size)> write_fn;
  // Injection point for tests: replaces the statvfs free-space query (bytes available to the caller).
  std::function<std::uint64_t(const std::string& dir)> free_bytes_fn;

  void validate() const;  // throws InvalidArgument naming the bad value
};

enum class PushResult : std::uint8_t { Queued, DroppedQueueFull, DroppedStopped };

struct RecorderStats {
  std::uint64_t frames_queued = 0;
  std::uint64_t frames_written = 0;     // durable and indexed
  std::uint64_t bytes_written = 0;      // frame file bytes
  std::uint64_t pixel_bytes = 0;        // Frame::data bytes of the written frames
  std::uint64_t dropped_queue_full = 0;
  std::uint64_t dropped_stopped = 0;    // pushed after the recorder stopped (disk full, error)
  // Written frame files removed again because their index lines could not be appended (only
  // without an index reserve, or on a file system without fallocate).
  std::uint64_t unindexed_removed = 0;
  std::size_t queue_high_water = 0;     // most frames ever waiting
  bool stopped = false;                 // the writer stopped before close() (disk space, I/O)
  std::string stop_reason;              // why, with the path and numbers; empty when not stopped
};

// Records frames from any number of cameras. push() is called by the capture thread and never
// blocks longer than options.push_wait; a writer thread encodes and writes. Not copyable.
class Recorder {
 public:
  // Creates DIR (and its parents); refuses a DIR that already holds a session.json (IoError).
  Recorder(const std::string& dir, RecorderOptions options = {});
  ~Recorder();  // close(), errors swallowed
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  // Adds a camera (DIR/cam<k>), rewrites session.json atomically; returns k. `settings` are
  // stored as strings in session.json (exposure, gain, pixel format, ...).
  int add_camera(const SourceInfo& info, const std::map<std::string, std::string>& settings = {});
  // Queues a frame of camera k (from add_camera). Thread-safe.
  PushResult push(int camera, Frame frame);
  // Writes everything queued, stops the writer, marks session.json closed. Idempotent.
  RecorderStats close();
  RecorderStats stats() const;
  const std::string& dir() const { return dir_; }

 private:
  struct Item {
    int camera;
    Frame frame;
  };
  struct Camera;
  struct Written;
  struct IndexTally;
  void writer_loop();
  // writer_loop's steps (recorder.cpp).
  std::vector<Item> next_batch();
  std::string write_frames(const std::vector<Item>& batch, std::vector<Written>& done);
  std::string write_frame_file(Camera& cam, const Frame& f, std::string& name, std::uint64_t& file_bytes);
  std::string ensure_index_room(Camera& cam);
  IndexTally index_frames(const std::vector<Written>& done, std::string& failure);
  int write_all(int fd, const void* data, std::size_t size) const;
  std::uint64_t free_bytes() const;
  void write_session(bool closed);
  void stop_with(const std::string& reason);

  std::string dir_;
  RecorderOptions options_;
  std::int64_t start_monotonic_ns_ = 0;
  std::int64_t start_wall_ns_ = 0;
  std::vector<std::unique_ptr<Camera>> cameras_;
  mutable std::mutex mutex_;
  std::condition_variable cv_items_;
  std::condition_variable cv_space_;
  std::deque<Item> queue_;
  std::size_t queue_bytes_ = 0;
  bool closing_ = false;
  bool closed_ = false;
  RecorderStats stats_;
  std::mutex session_mutex_;
  std::thread writer_;
};

// ---- Reading a recording -------------------------------------------------------------------

struct IndexEntry {
  std::size_t line = 0;   // 1-based line number in data.csv
  std::string file;       // relative to DIR/<cam>/data/, empty when the frame had no bytes
  Frame meta;             // every field but data
  std::uint64_t bytes = 0;    // Frame::data size
  std::uint32_t crc32c = 0;   // of Frame::data
};

// Bad index lines kept with their text, per camera; the rest are counted.
inline constexpr std::size_t kMaxBadLinesListed = 1000;

struct CameraIndex {
  std::string dir;        // "cam0"
  SourceInfo info;
  std::map<std::string, std::string> settings;
  std::vector<IndexEntry> entries;  // in index (recording) order
  // A last line without its newline or failing its line checksum: what a crash mid-append
  // leaves. Ignored; reported here.
  bool torn_tail = false;
  std::string torn_tail_text;
  // Lines before the last that fail to parse or fail their checksum (real damage).
  std::vector<std::string> bad_lines;  // "data.csv:LINE: why"; the first kMaxBadLinesListed
  std::uint64_t bad_lines_not_listed = 0;  // beyond them: counted, not kept (a 1 GB file of blank lines)
  // The camera cannot be read as recorded: its folder or data.csv missing, not a regular file,
  // unreadable or empty ("cam0/data.csv: missing; 35 files in cam0/data/ not checked"). Its
  // entries are then whatever could be read (usually none).
  std::vector<std::string> problems;
};

struct RecordingIndex {
  std::string dir;
  int version = 0;
  bool closed = false;           // session.json says the recorder closed it cleanly
  std::string stop_reason;       // from session.json when the recorder stopped early
  std::int64_t start_monotonic_ns = 0;
  std::int64_t start_wall_ns = 0;
  std::vector<CameraIndex> cameras;
  // What is wrong with the recording as a whole: no camera listed, a camera listed twice (the
  // second is dropped), "session.json: ...".
  std::vector<std::string> problems;
  // Legal but suspicious: a camera folder on disk that session.json does not list, ...
  std::vector<std::string> warnings;
};

// Reads session.json and every camera's data.csv. Throws IoError (no session.json), ParseError
// (malformed session.json, wrong format, newer version). What is wrong with one camera or index
// (missing, a directory, empty, bad lines) does not throw: it is reported in the result's
// problems, bad_lines and warnings, so that every camera is still read.
RecordingIndex read_recording_index(const std::string& dir);

enum class FrameLoad : std::uint8_t { Ok, Missing, Unreadable, ChecksumMismatch };
const char* to_string(FrameLoad load);

// Reads one indexed frame's bytes into frame.data (meta copied from the entry) and checks size
// and CRC-32C. Never throws for damaged data: the result says what is wrong.
FrameLoad load_frame(const std::string& camera_dir, const IndexEntry& entry, Frame& frame,
                     std::string* why = nullptr);

// ---- Checking a recording ------------------------------------------------------------------

struct DamagedFrame {
  std::string camera;  // "cam0"
  std::size_t line = 0;
  std::string file;
  std::string why;
};

struct CameraCheck {
  std::string dir;
  std::string camera_id;
  std::uint64_t frames = 0;        // indexed
  std::uint64_t good_frames = 0;   // recorded Good and intact on disk
  std::map<std::string, std::uint64_t> by_status;  // recorded status -> count
  std::uint64_t damaged = 0;       // indexed but missing, unreadable or checksum mismatch
  std::uint64_t sequence_gaps = 0; // frames missing between consecutive sequence numbers
  std::uint64_t gap_events = 0;
  std::uint64_t reorders = 0;      // host_monotonic_ns going backwards
  std::uint64_t orphan_files = 0;  // files in data/ no index line names (crash leftovers)
  bool torn_tail = false;
  std::vector<std::string> bad_lines;
  std::uint64_t bad_lines_not_listed = 0;
  std::vector<std::string> problems;  // CameraIndex::problems: the camera could not be checked
  std::uint64_t duplicates = 0;       // index lines naming a frame an earlier line already names
};

struct CheckReport {
  std::string dir;
  int version = 0;
  bool closed = false;
  std::string stop_reason;
  std::uint64_t frames = 0;
  std::uint64_t good_frames = 0;
  std::uint64_t damaged = 0;       // damaged frames + bad index lines + duplicates + problems
  std::vector<CameraCheck> cameras;
  std::vector<DamagedFrame> damage;  // every damaged frame, in order
  // RecordingIndex::problems (no camera, one listed twice); each counts as damage.
  std::vector<std::string> problems;
  // Legal but suspicious (not damage): unlisted camera folders, sequence numbers going back.
  std::vector<std::string> warnings;
  // True when nothing indexed is damaged and every listed camera could be checked (a torn tail or
  // an unclean close is not damage: the recording up to its last complete frame is intact).
  bool ok() const { return damaged == 0; }
};

// Verifies every indexed frame (present, decodable, size and CRC-32C). `progress` (may be empty)
// is called with (frames checked, frames total).
CheckReport check_recording(const std::string& dir,
                            const std::function<void(std::uint64_t, std::uint64_t)>& progress = {});

}  // namespace skyshade::capture
