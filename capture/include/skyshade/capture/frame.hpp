#pragma once
// A frame as every source delivers it (live Aravis, live V4L2, replay), and the one interface
// those sources share. docs/CAPTURE.md describes the semantics; docs/CONVENTIONS.md the clocks.
#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "skyshade/error.hpp"

namespace skyshade::capture {

// A replay has served its last frame (not an error of the data: the stream simply ended).
class EndOfStream : public Error {
 public:
  using Error::Error;
};

// A camera the system can see, for `skyshade cameras`.
struct DeviceInfo {
  std::string camera_id;  // what --camera takes, e.g. "aravis:Aravis-Fake-GV01"
  std::string kind;       // "aravis" or "v4l2"
  std::string protocol;   // "GigEVision", "USB3Vision", "V4L2"
  std::string vendor;
  std::string model;
  std::string serial;
  std::string address;    // IP address or /dev node
};

// Pixel layouts we carry without loss. 16-bit formats hold little-endian uint16 per sample with
// the sensor's value in the low bits (Mono12 in 16-bit containers is Mono16 with bits_per_sample
// 12). MJPEG keeps the camera's original bytes; decode happens downstream.
enum class PixelFormat : std::uint8_t {
  Mono8,
  Mono16,
  BayerRG8,
  BayerGR8,
  BayerGB8,
  BayerBG8,
  BayerRG16,
  BayerGR16,
  BayerGB16,
  BayerBG16,
  Rgb8,
  Yuyv,   // YUV 4:2:2, 2 bytes per pixel
  Mjpeg,  // compressed, variable size
};

const char* to_string(PixelFormat format);
// Throws InvalidArgument naming the text for an unknown format.
PixelFormat pixel_format_from_string(const std::string& text);
// Bytes per pixel for uncompressed formats; 0 for Mjpeg.
int bytes_per_pixel(PixelFormat format);

// Why a frame is (or is not) good. Only Good frames may be used as images; the others are
// counted and reported, and recorded with their status so a replay sees the same stream.
enum class FrameStatus : std::uint8_t {
  Good,
  Incomplete,  // missing packets / short payload
  Timeout,     // the buffer did not complete in time
  Corrupt,     // driver error flag, bad size, checksum mismatch on replay
};

const char* to_string(FrameStatus status);
FrameStatus frame_status_from_string(const std::string& text);

// The three clocks a frame carries (int64 ns). device_ns is the camera's own clock (0 when the
// device gives none); host_monotonic_ns is CLOCK_MONOTONIC when the frame was captured, as near
// as the transport says (Aravis: its first packet; V4L2: the driver's stamp where it is on
// CLOCK_MONOTONIC, uvcvideo's start of exposure; else when the host received it); wall_ns is
// CLOCK_REALTIME (UTC, Unix epoch) at the same instant.
struct FrameTimestamps {
  std::int64_t device_ns = 0;
  std::int64_t host_monotonic_ns = 0;
  std::int64_t wall_ns = 0;
};

struct Frame {
  std::string camera_id;        // stable identity, e.g. "aravis:Aravis-Fake-GV01", "v4l2:/dev/video0"
  std::uint64_t sequence = 0;   // per camera, from the device where it has one (gaps = drops)
  PixelFormat format = PixelFormat::Mono8;
  int width = 0;
  int height = 0;
  int bits_per_sample = 8;      // significant bits (8, 10, 12, 16)
  std::vector<std::uint8_t> data;  // row-major, no padding (stride = width * bytes_per_pixel)
  double exposure_requested_s = 0;  // what was asked for; 0 = unknown / auto
  double exposure_readback_s = 0;   // what the camera says it used; 0 = unknown
  double gain_db = 0;
  int bracket_index = -1;           // index within the exposure bracket, -1 = not bracketed
  std::uint64_t bracket_id = 0;     // which bracket this frame belongs to
  FrameTimestamps t;
  FrameStatus status = FrameStatus::Good;
};

struct SourceInfo {
  std::string camera_id;  // as in Frame::camera_id
  std::string vendor;
  std::string model;
  std::string serial;
  std::string kind;       // "aravis", "v4l2", "replay"
};

// Counters every source keeps (monotone over the source's life, across reconnects).
struct SourceStats {
  std::uint64_t frames_good = 0;
  std::uint64_t frames_incomplete = 0;
  std::uint64_t frames_timeout = 0;
  std::uint64_t frames_corrupt = 0;
  std::uint64_t sequence_gaps = 0;   // frames missing between consecutive sequence numbers
  std::uint64_t reconnects = 0;
  std::uint64_t packets_lost = 0;    // where the transport reports it (GigE Vision)
};

// One interface for live cameras and replay. Not thread-safe: one consumer thread.
class FrameSource {
 public:
  virtual ~FrameSource() = default;
  virtual SourceInfo info() const = 0;
  virtual void start() = 0;
  virtual void stop() = 0;
  // The next frame (good or not: check status), or nullopt when none arrived within timeout.
  // Throws IoError when the device is gone for good (after reconnect attempts) and EndOfStream
  // (below) when a replay has served its last frame.
  virtual std::optional<Frame> next(std::chrono::nanoseconds timeout) = 0;
  // Exposure control; sources that cannot set it return false.
  virtual bool set_exposure_s(double exposure_s) = 0;
  virtual bool set_gain_db(double gain_db) = 0;
  virtual SourceStats stats() const = 0;
};

}  // namespace skyshade::capture
