// The recorder: a bounded queue in front of one writer thread that makes every frame durable
// before its index line exists (docs/CAPTURE.md, "Crash safety").
#include <fcntl.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "recording_format.hpp"
#include "skyshade/base/unique_fd.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/capture/crc32c.hpp"
#include "skyshade/capture/recording.hpp"

namespace skyshade::capture {
namespace fs = std::filesystem;

namespace {

std::string errno_text(int e) { return std::string(std::strerror(e)); }

// The writer's group commit: at most this many frames per batch, and a bound on one index
// line (about 200 bytes in practice), so that one batch's lines need at most kBatchLineBytes.
constexpr std::size_t kMaxBatch = 16;
constexpr std::uint64_t kBatchLineBytes = kMaxBatch * 512;
// A reserve is renewed when half is used, and that half must still hold two batches' lines.
constexpr std::uint64_t kMinIndexReserve = 4 * kBatchLineBytes;

UniqueFd open_dir(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) throw IoError("cannot open directory " + path + ": " + errno_text(errno));
  return UniqueFd(fd);
}

}  // namespace

void RecorderOptions::validate() const {
  if (png_compression < 0 || png_compression > 9)
    throw InvalidArgument("png_compression " + std::to_string(png_compression) + " not in 0..9");
  if (queue_frames == 0) throw InvalidArgument("queue_frames must be at least 1");
  if (queue_bytes == 0) throw InvalidArgument("queue_bytes must be positive");
  if (push_wait.count() < 0) throw InvalidArgument("push_wait must not be negative");
  if (index_reserve_bytes != 0 && index_reserve_bytes < kMinIndexReserve)
    throw InvalidArgument("index_reserve_bytes " + std::to_string(index_reserve_bytes) + " below " +
                          std::to_string(kMinIndexReserve) + " (four batches of index lines), or 0 for none");
}

struct Recorder::Camera {
  std::string name;  // cam<k>
  SourceInfo info;
  std::map<std::string, std::string> settings;
  std::string path;       // DIR/cam<k>
  std::string data_path;  // DIR/cam<k>/data
  UniqueFd data_dir;
  UniqueFd index;
  off_t index_size = 0;
  off_t reserved_end = 0;       // index bytes allocated up to here (>= index_size) by fallocate
  bool reserve_active = false;  // false: no reserve asked for, or fallocate unsupported here
  std::uint64_t frames = 0;

  // Allocates `bytes` past the index's end (its size unchanged); 0, or the errno.
  int reserve_index(off_t bytes) {
    if (::fallocate(index.get(), FALLOC_FL_KEEP_SIZE, index_size, bytes) != 0) return errno;
    reserved_end = index_size + bytes;
    return 0;
  }
};

// writer_loop's record of a frame written, its index line still to append.
struct Recorder::Written {
  Camera* cam;
  std::string line;
  std::uint64_t pixel_bytes;
  std::uint64_t file_bytes;
  std::string name;  // the frame file ("" for a frame without data)
};

// What index_frames appended.
struct Recorder::IndexTally {
  std::uint64_t written = 0, bytes = 0, pixels = 0, unindexed_removed = 0;
};

Recorder::Recorder(const std::string& dir, RecorderOptions options)
    : dir_(dir), options_(std::move(options)) {
  options_.validate();
  std::error_code ec;
  fs::create_directories(dir_, ec);
  if (ec) throw IoError("cannot create recording directory " + dir_ + ": " + ec.message());
  if (fs::exists(fs::path(dir_) / "session.json"))
    throw IoError(dir_ + " already holds a recording (session.json); choose a new directory");
  start_monotonic_ns_ = monotonic_now_ns();
  start_wall_ns_ = wall_now_ns();
  write_session(false);
  writer_ = std::thread([this] { writer_loop(); });
}

Recorder::~Recorder() {
  try {
    close();
  } catch (...) {  // a destructor must not throw; close() reports through stats
  }
}

void Recorder::write_session(bool closed) {
  std::lock_guard session_lock(session_mutex_);
  nlohmann::json j;
  j["format"] = kRecordingFormat;
  j["version"] = kRecordingVersion;
  j["clocks"] = {{"start_monotonic_ns", start_monotonic_ns_},
                 {"start_wall_ns", start_wall_ns_},
                 {"host_monotonic", "CLOCK_MONOTONIC"},
                 {"wall", "CLOCK_REALTIME, UTC, Unix epoch"},
                 {"index_t_ns", "wall_ns (host_monotonic_ns when the frame has no wall time)"}};
  char host[256] = {0};
  if (gethostname(host, sizeof host - 1) == 0) j["host"] = host;
  j["writer"] = {{"durability", options_.durability == Durability::Full ? "full" : "kernel"},
                 {"png_compression", options_.png_compression}};
  nlohmann::json cams = nlohmann::json::array();
  {
    std::lock_guard lock(mutex_);
    for (const auto& c : cameras_) {
      cams.push_back({{"dir", c->name},
                      {"camera_id", c->info.camera_id},
                      {"vendor", c->info.vendor},
                      {"model", c->info.model},
                      {"serial", c->info.serial},
                      {"kind", c->info.kind},
                      {"settings", c->settings}});
    }
    if (closed) {
      j["closed"] = {{"wall_ns", wall_now_ns()},
                     {"frames_written", stats_.frames_written},
                     {"dropped_queue_full", stats_.dropped_queue_full},
                     {"dropped_stopped", stats_.dropped_stopped}};
      if (stats_.stopped) j["stop_reason"] = stats_.stop_reason;
    }
  }
  j["cameras"] = cams;
  // Camera ids come from devices: invalid UTF-8 becomes U+FFFD rather than a type_error.
  const std::string text = j.dump(2, ' ', false, nlohmann::json::error_handler_t::replace) + "\n";
  const std::string tmp = dir_ + "/.session.json.tmp";
  const std::string final_path = dir_ + "/session.json";
  UniqueFd fd(::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644));
  if (fd.get() < 0) throw IoError("cannot write " + tmp + ": " + errno_text(errno));
  // On any failure the old session.json stays as it was (the rename is atomic); no temp is left.
  auto fail = [&](const std::string& what) {
    const int e = errno;
    fd.reset();
    ::unlink(tmp.c_str());
    throw IoError(what + " " + tmp + ": " + errno_text(e));
  };
  std::size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(fd.get(), text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) fail("cannot write");
    done += static_cast<std::size_t>(n);
  }
  if (options_.durability == Durability::Full && ::fsync(fd.get()) != 0) fail("fsync");
  fd.reset();
  if (::rename(tmp.c_str(), final_path.c_str()) != 0) fail("cannot rename");
  if (options_.durability == Durability::Full) {
    UniqueFd d = open_dir(dir_);
    ::fsync(d.get());
  }
}

int Recorder::add_camera(const SourceInfo& info, const std::map<std::string, std::string>& settings) {
  auto cam = std::make_unique<Camera>();
  int index = 0;
  {
    std::lock_guard lock(mutex_);
    if (closing_) throw InvalidArgument("add_camera after close()");
    index = static_cast<int>(cameras_.size());
  }
  cam->name = "cam" + std::to_string(index);
  cam->info = info;
  cam->settings = settings;
  cam->path = dir_ + "/" + cam->name;
  cam->data_path = cam->path + "/data";
  std::error_code ec;
  fs::create_directories(cam->data_path, ec);
  if (ec) throw IoError("cannot create " + cam->data_path + ": " + ec.message());
  cam->data_dir = open_dir(cam->data_path);
  const std::string index_path = cam->path + "/data.csv";
  cam->index = UniqueFd(::open(index_path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644));
  if (cam->index.get() < 0) throw IoError("cannot create " + index_path + ": " + errno_text(errno));
  const std::string header = std::string(detail::kIndexHeader) + "\n";
  if (::write(cam->index.get(), header.data(), header.size()) != static_cast<ssize_t>(header.size()))
    throw IoError("cannot write " + index_path + ": " + errno_text(errno));
  cam->index_size = static_cast<off_t>(header.size());
  cam->reserved_end = cam->index_size;
  if (options_.index_reserve_bytes > 0) {
    const off_t want = static_cast<off_t>(options_.index_reserve_bytes);
    const int err = cam->reserve_index(want);
    cam->reserve_active = err == 0;
    if (err == ENOSPC || err == EDQUOT)
      throw IoError("cannot reserve " + std::to_string(want) + " bytes for " + index_path + ": " +
                    errno_text(err) + " (the disk is full)");
    // any other error (no fallocate here: EOPNOTSUPP, ENOSYS, EINVAL): record without a reserve
  }
  if (options_.durability == Durability::Full) {
    ::fsync(cam->index.get());
    UniqueFd d = open_dir(cam->path);
    ::fsync(d.get());
  }
  {
    std::lock_guard lock(mutex_);
    cameras_.push_back(std::move(cam));
  }
  write_session(false);
  return index;
}

PushResult Recorder::push(int camera, Frame frame) {
  std::unique_lock lock(mutex_);
  if (camera < 0 || static_cast<std::size_t>(camera) >= cameras_.size())
    throw InvalidArgument("push: no camera " + std::to_string(camera) + " (add_camera first)");
  if (stats_.stopped || closing_) {
    ++stats_.dropped_stopped;
    return PushResult::DroppedStopped;
  }
  const std::size_t bytes = frame.data.size();
  auto has_room = [&] {
    return queue_.size() < options_.queue_frames &&
           (queue_.empty() || queue_bytes_ + bytes <= options_.queue_bytes);
  };
  if (!has_room() && options_.push_wait.count() > 0)
    cv_space_.wait_for(lock, options_.push_wait,
                       [&] { return has_room() || stats_.stopped || closing_; });
  if (stats_.stopped || closing_) {
    ++stats_.dropped_stopped;
    return PushResult::DroppedStopped;
  }
  if (!has_room()) {
    ++stats_.dropped_queue_full;
    return PushResult::DroppedQueueFull;
  }
  queue_bytes_ += bytes;
  queue_.push_back(Item{camera, std::move(frame)});
  ++stats_.frames_queued;
  stats_.queue_high_water = std::max(stats_.queue_high_water, queue_.size());
  cv_items_.notify_one();
  return PushResult::Queued;
}

void Recorder::stop_with(const std::string& reason) {
  std::lock_guard lock(mutex_);
  if (!stats_.stopped) {
    stats_.stopped = true;
    stats_.stop_reason = reason;
  }
  // What is still queued will never be written: count it as dropped, free the memory.
  stats_.dropped_stopped += queue_.size();
  queue_.clear();
  queue_bytes_ = 0;
  cv_space_.notify_all();
}

// Writes all of data to fd (through options_.write_fn when set); 0, or the errno.
int Recorder::write_all(int fd, const void* data, std::size_t size) const {
  const auto* p = static_cast<const std::uint8_t*>(data);
  while (size > 0) {
    const long n = options_.write_fn ? options_.write_fn(fd, p, size) : ::write(fd, p, size);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) return errno;
    if (n == 0) return EIO;
    p += n;
    size -= static_cast<std::size_t>(n);
  }
  return 0;
}

std::uint64_t Recorder::free_bytes() const {
  if (options_.free_bytes_fn) return options_.free_bytes_fn(dir_);
  struct statvfs s {};
  if (::statvfs(dir_.c_str(), &s) != 0) return UINT64_MAX;  // unknown: let write() decide
  return static_cast<std::uint64_t>(s.f_bavail) * s.f_frsize;
}

// Before a camera's frame files are written: room for their index lines, allocated already.
// Renews the reserve when half is used; when the disk cannot give more and what is left
// might not hold a batch's lines, returns the reason to stop (before any frame is written
// that could not be indexed).
std::string Recorder::ensure_index_room(Camera& cam) {
  if (!cam.reserve_active) return {};
  const off_t left = cam.reserved_end - cam.index_size;
  const off_t want = static_cast<off_t>(options_.index_reserve_bytes);
  if (left >= want / 2) return {};
  const int err = cam.reserve_index(want);
  if (err == 0) return {};
  if (left >= static_cast<off_t>(kBatchLineBytes)) return {};  // this batch's lines still fit
  return (err == ENOSPC || err == EDQUOT ? "disk full: no room left to index further frames in " : "cannot extend ") +
         cam.path + "/data.csv (" + errno_text(err) + "); recording stopped, everything before is intact";
}

// The next frames to write, at most kMaxBatch; waits for them. Empty: closing and drained.
std::vector<Recorder::Item> Recorder::next_batch() {
  std::vector<Item> batch;
  std::unique_lock lock(mutex_);
  cv_items_.wait(lock, [&] { return !queue_.empty() || closing_; });
  if (queue_.empty()) return batch;  // closing and drained
  while (!queue_.empty() && batch.size() < kMaxBatch) {
    queue_bytes_ -= queue_.front().frame.data.size();
    batch.push_back(std::move(queue_.front()));
    queue_.pop_front();
  }
  cv_space_.notify_all();
  return batch;
}

// One frame's file: encoded, written under a temporary name (fsynced with Durability::Full),
// renamed to its final name (set in `name`). Returns the reason to stop, or "".
std::string Recorder::write_frame_file(Camera& cam, const Frame& f, std::string& name, std::uint64_t& file_bytes) {
  std::vector<std::uint8_t> file;
  try {
    file = detail::encode_frame_file(f, options_.png_compression);
  } catch (const std::exception& e) {
    return std::string("cannot encode frame ") + std::to_string(f.sequence) + ": " + e.what();
  }
  const std::uint64_t avail = free_bytes();
  if (avail < file.size() + options_.min_free_bytes)
    return "disk space guard: " + std::to_string(avail >> 20) + " MiB free on " + dir_ + ", a frame needs " +
           std::to_string(file.size()) + " bytes and " + std::to_string(options_.min_free_bytes >> 20) +
           " MiB are kept free; recording stopped, everything before is intact";
  const bool full = options_.durability == Durability::Full;
  const std::int64_t t_ns = f.t.wall_ns != 0 ? f.t.wall_ns : f.t.host_monotonic_ns;
  const std::string ext = detail::frame_extension(f);
  const std::string tmp = ".tmp-" + std::to_string(t_ns) + "." + ext;
  UniqueFd fd(::openat(cam.data_dir.get(), tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644));
  int err = fd.get() < 0 ? errno : write_all(fd.get(), file.data(), file.size());
  if (err == 0 && full && ::fsync(fd.get()) != 0) err = errno;
  fd.reset();
  if (err == 0) {
    for (int k = 0;; ++k) {
      name = std::to_string(t_ns) + (k == 0 ? "" : "_" + std::to_string(k)) + "." + ext;
      if (::renameat2(cam.data_dir.get(), tmp.c_str(), cam.data_dir.get(), name.c_str(), RENAME_NOREPLACE) == 0)
        break;
      if (errno != EEXIST) {
        err = errno;
        break;
      }
    }
  }
  if (err != 0) {
    ::unlinkat(cam.data_dir.get(), tmp.c_str(), 0);
    return (err == ENOSPC ? "disk full writing " : "cannot write ") + cam.data_path + "/" + tmp + ": " +
           errno_text(err) + "; recording stopped, everything before is intact";
  }
  file_bytes = file.size();
  return {};
}

// The batch's frame files, in order, until one fails (the reason returned; "" when none did).
// done: the frames written, with their index lines.
std::string Recorder::write_frames(const std::vector<Item>& batch, std::vector<Written>& done) {
  for (const auto& item : batch) {
    Camera* cam = nullptr;
    {
      std::lock_guard lock(mutex_);
      cam = cameras_[static_cast<std::size_t>(item.camera)].get();
    }
    if (std::string no_room = ensure_index_room(*cam); !no_room.empty()) return no_room;
    const Frame& f = item.frame;
    const std::uint32_t crc = crc32c(f.data.data(), f.data.size());
    std::string name;
    std::uint64_t file_bytes = 0;
    if (!f.data.empty())
      if (std::string failure = write_frame_file(*cam, f, name, file_bytes); !failure.empty()) return failure;
    done.push_back({cam, detail::format_index_line(name, f, f.data.size(), crc), f.data.size(), file_bytes, name});
  }
  return {};
}

// The written frames' index lines, appended in order until one fails (failure says why); the
// frames of the rest of the batch, which will never be indexed, removed.
Recorder::IndexTally Recorder::index_frames(const std::vector<Written>& done, std::string& failure) {
  IndexTally tally;
  const bool full = options_.durability == Durability::Full;
  std::vector<Camera*> touched;
  for (std::size_t k = 0; k < done.size(); ++k) {
    const Written& d = done[k];
    const int err = write_all(d.cam->index.get(), d.line.data(), d.line.size());
    if (err != 0) {
      // Leave no torn line behind when we can: cut the index back to its last whole line.
      if (::ftruncate(d.cam->index.get(), d.cam->index_size) != 0) failure = "(index not cut back) ";
      failure += (err == ENOSPC ? "disk full appending to " : "cannot append to ") + d.cam->path +
                 "/data.csv: " + errno_text(err) + "; recording stopped, everything before is intact";
      // This frame and the rest of the batch will never be indexed: remove their files, so a
      // full disk leaves no frames that no index line names (and frees the space).
      for (std::size_t r = k; r < done.size(); ++r)
        if (!done[r].name.empty()) {
          ::unlinkat(done[r].cam->data_dir.get(), done[r].name.c_str(), 0);
          ++tally.unindexed_removed;
        }
      break;
    }
    d.cam->index_size += static_cast<off_t>(d.line.size());
    ++d.cam->frames;
    ++tally.written;
    tally.bytes += d.file_bytes;
    tally.pixels += d.pixel_bytes;
    if (std::find(touched.begin(), touched.end(), d.cam) == touched.end()) touched.push_back(d.cam);
  }
  if (full)
    for (Camera* c : touched) ::fdatasync(c->index.get());
  return tally;
}

void Recorder::writer_loop() {
  const bool full = options_.durability == Durability::Full;
  for (;;) {
    const std::vector<Item> batch = next_batch();
    if (batch.empty()) return;  // closing and drained
    std::vector<Written> done;
    std::string failure = write_frames(batch, done);
    // The frames are durable once their directory entries are: then their index lines may exist.
    if (full) {
      std::vector<Camera*> synced;
      for (const auto& d : done)
        if (std::find(synced.begin(), synced.end(), d.cam) == synced.end()) {
          ::fsync(d.cam->data_dir.get());
          synced.push_back(d.cam);
        }
    }
    const IndexTally tally = index_frames(done, failure);
    {
      std::lock_guard lock(mutex_);
      stats_.frames_written += tally.written;
      stats_.bytes_written += tally.bytes;
      stats_.pixel_bytes += tally.pixels;
      stats_.unindexed_removed += tally.unindexed_removed;
      if (!failure.empty()) stats_.dropped_stopped += batch.size() - tally.written;
    }
    if (!failure.empty()) stop_with(failure);
  }
}

RecorderStats Recorder::close() {
  {
    std::lock_guard lock(mutex_);
    if (closed_) return stats_;
    closing_ = true;
    cv_items_.notify_all();
    cv_space_.notify_all();
  }
  if (writer_.joinable()) writer_.join();
  {
    std::lock_guard lock(mutex_);
    for (auto& c : cameras_) {
      // Give the unused reserve back (it would otherwise stay allocated past the end of file);
      // 64 KiB more, as a block the reserve's end only partly covers is kept by a shorter hole.
      if (c->reserve_active && c->reserved_end > c->index_size)
        ::fallocate(c->index.get(), FALLOC_FL_PUNCH_HOLE | FALLOC_FL_KEEP_SIZE, c->index_size,
                    c->reserved_end - c->index_size + 65536);
      c->index.reset();
      c->data_dir.reset();
    }
    closed_ = true;
  }
  try {
    write_session(true);
  } catch (const Error& e) {  // e.g. the disk that stopped the recording is full: frames are fine
    std::lock_guard lock(mutex_);
    stats_.stop_reason += std::string(stats_.stop_reason.empty() ? "" : "; ") +
                          "session.json not marked closed: " + e.what();
  }
  return stats();
}

RecorderStats Recorder::stats() const {
  std::lock_guard lock(mutex_);
  return stats_;
}

}  // namespace skyshade::capture
