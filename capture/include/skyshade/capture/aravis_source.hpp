#pragma once
// GigE Vision / USB3 Vision cameras through Aravis 0.8 (arv_camera_* helpers only, so the same
// code drives SFNC cameras with ExposureTime and the fake with ExposureTimeAbs). docs/CAPTURE.md
// ("Aravis, brackets and auto-exposure") describes the loss/reconnect state machine.
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "skyshade/capture/bracket.hpp"
#include "skyshade/capture/frame.hpp"

namespace skyshade::capture {

// Every Aravis device reachable now (GigE discovery and USB3). Never throws for "none".
std::vector<DeviceInfo> list_aravis_devices();

// Connection events, reported from next() as they happen (never from another thread).
enum class AravisEvent : std::uint8_t {
  Lost,          // no frame (or control lost): the camera is treated as gone from now
  Reconnected,   // reopened by id, settings re-applied, streaming again
  ReconnectFailed,  // one attempt failed; backoff continues
};
const char* to_string(AravisEvent event);

struct AravisOptions {
  std::string device_id;        // Aravis id (as list_aravis_devices gives after "aravis:"), or
                                // an IP address; empty = the first device found
  std::string pixel_format;     // GenICam name ("Mono8", "Mono12", "Mono16", "BayerRG8", ...);
                                // empty = leave the camera's
  double exposure_s = 0;        // 0 = leave the camera's
  std::optional<double> gain;   // arv_camera_set_gain units (dB on SFNC "Gain", raw on "GainRaw")
  double frame_rate_hz = 0;     // 0 = leave the camera's
  std::optional<int> width, height;  // region of interest, centred offsets left as they are
  // GigE Vision transport. Packet size 0 = negotiate (arv_camera_gv_auto_packet_size).
  int packet_size = 0;
  bool socket_buffer_auto = true;   // ARV_GV_STREAM_SOCKET_BUFFER_AUTO: sized to the payload
  int socket_buffer_bytes = 0;      // FIXED mode only; 0 = Aravis' default (too small at 4 MP)
  bool packet_socket = false;       // false: ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED (a root
                                    // packet socket gets nothing on loopback, FACTS)
  bool packet_resend = true;
  std::chrono::microseconds packet_timeout{20000};   // Aravis "packet-timeout"
  std::chrono::microseconds frame_retention{200000}; // Aravis "frame-retention"
  int n_buffers = 16;
  // Loss detection and reconnect. Lost: control-lost from Aravis, or no frame for lost_after
  // while free-running (while triggered: lost_after since a trigger without its frame).
  std::chrono::milliseconds lost_after{1000};
  std::chrono::milliseconds reconnect_initial_backoff{100};
  std::chrono::milliseconds reconnect_max_backoff{2000};
  std::chrono::milliseconds give_up_after{30000};  // lost this long: next() throws IoError
  // Also give up after this many failed reconnect attempts in a row since the loss (0 = no
  // limit, only give_up_after). A count, not a time: it does not depend on how busy the host is.
  int give_up_after_attempts = 0;
  std::function<void(AravisEvent, const std::string& detail)> on_event;  // optional

  void validate() const;  // throws InvalidArgument naming the bad value
};

// Where the connection stands (in addition to SourceStats).
struct AravisLinkStats {
  bool connected = false;
  std::uint64_t losses = 0;              // times the camera was declared lost
  std::uint64_t reconnect_attempts = 0;
  std::uint64_t reconnect_failures = 0;     // attempts that failed (ReconnectFailed events)
  std::uint64_t failures_since_loss = 0;    // failed attempts since the last loss, 0 once back
  std::uint64_t packets_resent = 0;      // ArvGvStream n_resent_packets, summed over streams
  std::uint64_t frames_size_mismatch = 0;   // counted as Corrupt too
  std::int64_t last_loss_host_ns = 0;       // when the last loss was declared
  std::int64_t last_frame_before_loss_host_ns = 0;
  double last_reconnect_s = 0;           // loss declared -> streaming again
  double exposure_readback_s = 0;        // arv_camera_get_exposure_time after the last change
  int packet_size_bytes = 0;             // GigE Vision: the negotiated GVSP packet size
};

class AravisSource final : public FrameSource, public SoftwareTrigger {
 public:
  // Opens the camera and applies the options (throws IoError if it cannot be opened or a
  // setting is refused; InvalidArgument for bad options or an unsupported pixel format).
  explicit AravisSource(AravisOptions options);
  ~AravisSource() override;
  AravisSource(const AravisSource&) = delete;
  AravisSource& operator=(const AravisSource&) = delete;

  SourceInfo info() const override;
  void start() override;
  void stop() override;
  std::optional<Frame> next(std::chrono::nanoseconds timeout) override;
  bool set_exposure_s(double exposure_s) override;  // writes, then reads back (quantised value)
  bool set_gain_db(double gain) override;
  SourceStats stats() const override;

  bool set_software_trigger_mode(bool enabled) override;
  bool software_trigger_mode() const override;
  void trigger() override;

  AravisLinkStats link_stats() const;
  const AravisOptions& options() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Aravis pixel format code -> our layout, bits per sample and whether it arrives packed (12-bit
// packed formats are unpacked to 16-bit containers). nullopt when we cannot carry it losslessly.
struct AravisFormatMapping {
  PixelFormat format;
  int bits_per_sample;
  enum class Packing : std::uint8_t { None, Mono12Packed, Mono12p } packing;
};
std::optional<AravisFormatMapping> map_aravis_pixel_format(std::uint32_t arv_pixel_format);

// 12-bit unpacking (exposed for tests). Both take ceil(n_pixels / 2) * 3 bytes.
// GigE Vision "Mono12Packed": b0 = p0[11:4], b1 = p0[3:0] | p1[3:0] << 4, b2 = p1[11:4].
// GenICam PFNC "Mono12p" (LSB first): b0 = p0[7:0], b1 = p0[11:8] | p1[3:0] << 4, b2 = p1[11:4].
void unpack_mono12_packed(const std::uint8_t* in, std::size_t n_pixels, std::uint16_t* out);
void unpack_mono12p(const std::uint8_t* in, std::size_t n_pixels, std::uint16_t* out);

}  // namespace skyshade::capture
