#include "skyshade/capture/aravis_source.hpp"

#include <arv.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <mutex>
#include <thread>
#include <utility>

#include "skyshade/capture/clock.hpp"
#include "skyshade/error.hpp"

namespace skyshade::capture {
namespace {

// PFNC Mono12p; Aravis 0.8 names only the Bayer 12p codes.
constexpr std::uint32_t kMono12p = 0x010c0047u;

struct GObjectUnref {
  void operator()(gpointer p) const {
    if (p != nullptr) g_object_unref(p);
  }
};
template <class T>
using GPtr = std::unique_ptr<T, GObjectUnref>;

// One GError, freed on scope exit; check() turns it into IoError.
class GErr {
 public:
  GErr() = default;
  GErr(const GErr&) = delete;
  GErr& operator=(const GErr&) = delete;
  ~GErr() { clear(); }
  GError** out() {
    clear();
    return &e_;
  }
  explicit operator bool() const { return e_ != nullptr; }
  std::string message() const { return e_ != nullptr ? e_->message : ""; }
  void clear() {
    if (e_ != nullptr) g_error_free(e_);
    e_ = nullptr;
  }
  void check(const std::string& what) {
    if (e_ == nullptr) return;
    std::string msg = what + ": " + e_->message;
    clear();
    throw IoError(msg);
  }

 private:
  GError* e_ = nullptr;
};

std::string or_empty(const char* s) { return s != nullptr ? s : ""; }

std::int64_t to_ns(std::chrono::nanoseconds d) { return static_cast<std::int64_t>(d.count()); }

// Sets a GObject property only where the class has it (Aravis versions differ).
template <class V>
void set_property_if_present(gpointer object, const char* name, V value) {
  if (g_object_class_find_property(G_OBJECT_GET_CLASS(object), name) != nullptr)
    g_object_set(object, name, value, nullptr);
}

// Shared with GLib: the control-lost handler may fire on Aravis' heartbeat thread after we
// start tearing down, so the flag lives until GLib drops its reference (destroy notify).
using LostFlag = std::shared_ptr<std::atomic<bool>>;

void on_control_lost(ArvDevice* /*device*/, gpointer user_data) {
  (*static_cast<LostFlag*>(user_data))->store(true);
}
void free_lost_flag(gpointer data, GClosure* /*closure*/) { delete static_cast<LostFlag*>(data); }

}  // namespace

const char* to_string(AravisEvent event) {
  switch (event) {
    case AravisEvent::Lost:
      return "lost";
    case AravisEvent::Reconnected:
      return "reconnected";
    case AravisEvent::ReconnectFailed:
      return "reconnect-failed";
  }
  return "unknown";
}

void AravisOptions::validate() const {
  auto positive_or_zero = [](double v, const char* name) {
    if (!std::isfinite(v) || v < 0)
      throw InvalidArgument(std::string("aravis: ") + name + " = " + std::to_string(v) +
                            " (must be finite and >= 0)");
  };
  positive_or_zero(exposure_s, "exposure_s");
  positive_or_zero(frame_rate_hz, "frame_rate_hz");
  if (gain && !std::isfinite(*gain))
    throw InvalidArgument("aravis: gain = " + std::to_string(*gain) + " (must be finite)");
  if (width && *width <= 0) throw InvalidArgument("aravis: width = " + std::to_string(*width));
  if (height && *height <= 0) throw InvalidArgument("aravis: height = " + std::to_string(*height));
  if (packet_size < 0 || packet_size > 65535)
    throw InvalidArgument("aravis: packet_size = " + std::to_string(packet_size));
  if (socket_buffer_bytes < 0)
    throw InvalidArgument("aravis: socket_buffer_bytes = " + std::to_string(socket_buffer_bytes));
  if (n_buffers < 2 || n_buffers > 1024)
    throw InvalidArgument("aravis: n_buffers = " + std::to_string(n_buffers) + " (2..1024)");
  if (packet_timeout.count() <= 0 || frame_retention.count() <= 0)
    throw InvalidArgument("aravis: packet_timeout and frame_retention must be > 0");
  if (lost_after.count() <= 0 || reconnect_initial_backoff.count() <= 0 ||
      reconnect_max_backoff < reconnect_initial_backoff || give_up_after.count() <= 0)
    throw InvalidArgument(
        "aravis: lost_after, reconnect backoffs (initial <= max) and give_up_after must be > 0");
  if (give_up_after_attempts < 0)
    throw InvalidArgument("aravis: give_up_after_attempts = " + std::to_string(give_up_after_attempts) +
                          " (must be >= 0; 0 = no limit)");
}

std::optional<AravisFormatMapping> map_aravis_pixel_format(std::uint32_t f) {
  using P = AravisFormatMapping::Packing;
  switch (f) {
    case ARV_PIXEL_FORMAT_MONO_8: return AravisFormatMapping{PixelFormat::Mono8, 8, P::None};
    case ARV_PIXEL_FORMAT_MONO_10: return AravisFormatMapping{PixelFormat::Mono16, 10, P::None};
    case ARV_PIXEL_FORMAT_MONO_12: return AravisFormatMapping{PixelFormat::Mono16, 12, P::None};
    case ARV_PIXEL_FORMAT_MONO_14: return AravisFormatMapping{PixelFormat::Mono16, 14, P::None};
    case ARV_PIXEL_FORMAT_MONO_16: return AravisFormatMapping{PixelFormat::Mono16, 16, P::None};
    case ARV_PIXEL_FORMAT_MONO_12_PACKED:
      return AravisFormatMapping{PixelFormat::Mono16, 12, P::Mono12Packed};
    case kMono12p: return AravisFormatMapping{PixelFormat::Mono16, 12, P::Mono12p};
    case ARV_PIXEL_FORMAT_BAYER_RG_8: return AravisFormatMapping{PixelFormat::BayerRG8, 8, P::None};
    case ARV_PIXEL_FORMAT_BAYER_GR_8: return AravisFormatMapping{PixelFormat::BayerGR8, 8, P::None};
    case ARV_PIXEL_FORMAT_BAYER_GB_8: return AravisFormatMapping{PixelFormat::BayerGB8, 8, P::None};
    case ARV_PIXEL_FORMAT_BAYER_BG_8: return AravisFormatMapping{PixelFormat::BayerBG8, 8, P::None};
    case ARV_PIXEL_FORMAT_BAYER_RG_10: return AravisFormatMapping{PixelFormat::BayerRG16, 10, P::None};
    case ARV_PIXEL_FORMAT_BAYER_GR_10: return AravisFormatMapping{PixelFormat::BayerGR16, 10, P::None};
    case ARV_PIXEL_FORMAT_BAYER_GB_10: return AravisFormatMapping{PixelFormat::BayerGB16, 10, P::None};
    case ARV_PIXEL_FORMAT_BAYER_BG_10: return AravisFormatMapping{PixelFormat::BayerBG16, 10, P::None};
    case ARV_PIXEL_FORMAT_BAYER_RG_12: return AravisFormatMapping{PixelFormat::BayerRG16, 12, P::None};
    case ARV_PIXEL_FORMAT_BAYER_GR_12: return AravisFormatMapping{PixelFormat::BayerGR16, 12, P::None};
    case ARV_PIXEL_FORMAT_BAYER_GB_12: return AravisFormatMapping{PixelFormat::BayerGB16, 12, P::None};
    case ARV_PIXEL_FORMAT_BAYER_BG_12: return AravisFormatMapping{PixelFormat::BayerBG16, 12, P::None};
    case ARV_PIXEL_FORMAT_BAYER_RG_16: return AravisFormatMapping{PixelFormat::BayerRG16, 16, P::None};
    case ARV_PIXEL_FORMAT_BAYER_GR_16: return AravisFormatMapping{PixelFormat::BayerGR16, 16, P::None};
    case ARV_PIXEL_FORMAT_BAYER_GB_16: return AravisFormatMapping{PixelFormat::BayerGB16, 16, P::None};
    case ARV_PIXEL_FORMAT_BAYER_BG_16: return AravisFormatMapping{PixelFormat::BayerBG16, 16, P::None};
    case ARV_PIXEL_FORMAT_RGB_8_PACKED: return AravisFormatMapping{PixelFormat::Rgb8, 8, P::None};
    case ARV_PIXEL_FORMAT_YUV_422_YUYV_PACKED:
      return AravisFormatMapping{PixelFormat::Yuyv, 8, P::None};
    default: return std::nullopt;
  }
}

void unpack_mono12_packed(const std::uint8_t* in, std::size_t n, std::uint16_t* out) {
  for (std::size_t i = 0; i + 1 < n; i += 2, in += 3) {
    out[i] = static_cast<std::uint16_t>((in[0] << 4) | (in[1] & 0x0f));
    out[i + 1] = static_cast<std::uint16_t>((in[2] << 4) | (in[1] >> 4));
  }
  if (n % 2 == 1) out[n - 1] = static_cast<std::uint16_t>((in[0] << 4) | (in[1] & 0x0f));
}

void unpack_mono12p(const std::uint8_t* in, std::size_t n, std::uint16_t* out) {
  for (std::size_t i = 0; i + 1 < n; i += 2, in += 3) {
    out[i] = static_cast<std::uint16_t>(in[0] | ((in[1] & 0x0f) << 8));
    out[i + 1] = static_cast<std::uint16_t>((in[1] >> 4) | (in[2] << 4));
  }
  if (n % 2 == 1) out[n - 1] = static_cast<std::uint16_t>(in[0] | ((in[1] & 0x0f) << 8));
}

std::vector<DeviceInfo> list_aravis_devices() {
  arv_update_device_list();
  std::vector<DeviceInfo> out;
  const unsigned n = arv_get_n_devices();
  for (unsigned i = 0; i < n; ++i) {
    DeviceInfo d;
    d.camera_id = "aravis:" + or_empty(arv_get_device_id(i));
    d.kind = "aravis";
    d.protocol = or_empty(arv_get_device_protocol(i));
    d.vendor = or_empty(arv_get_device_vendor(i));
    d.model = or_empty(arv_get_device_model(i));
    d.serial = or_empty(arv_get_device_serial_nbr(i));
    d.address = or_empty(arv_get_device_address(i));
    out.push_back(std::move(d));
  }
  return out;
}

struct AravisSource::Impl {
  AravisOptions opt;
  GPtr<ArvCamera> camera;
  GPtr<ArvStream> stream;
  ArvDevice* device = nullptr;  // borrowed from camera
  gulong lost_handler = 0;
  LostFlag control_lost = std::make_shared<std::atomic<bool>>(false);

  SourceInfo source_info;
  AravisFormatMapping mapping{PixelFormat::Mono8, 8, AravisFormatMapping::Packing::None};
  bool running = false;       // the user called start() and not stop()
  bool connected = false;
  bool trigger_mode = false;
  double exposure_requested_s = 0;
  double exposure_readback_s = 0;
  std::optional<double> gain;
  double gain_readback = 0;

  // Loss / reconnect.
  std::int64_t last_activity_ns = 0;  // last buffer (any status), start or reconnect
  std::int64_t trigger_pending_since_ns = 0;  // 0 = no trigger waiting for its frame
  std::int64_t lost_since_ns = 0;
  std::int64_t next_attempt_ns = 0;
  std::int64_t backoff_ns = 0;

  // Sequence unwrapping (GigE Vision 1 block ids are 16-bit and skip 0).
  bool have_raw = false;
  std::uint64_t last_raw = 0;
  std::uint64_t raw_epoch = 0;
  bool have_seq = false;
  std::uint64_t last_seq = 0;
  std::uint64_t seq_offset = 0;

  SourceStats stats;
  AravisLinkStats link;
  std::vector<std::thread> reapers;  // releasing the objects of lost connections
  std::uint64_t base_missing = 0, base_resent = 0;

  void emit(AravisEvent e, const std::string& detail) const {
    if (opt.on_event) opt.on_event(e, detail);
  }

  void open() {
    GErr err;
    camera.reset(arv_camera_new(opt.device_id.empty() ? nullptr : opt.device_id.c_str(),
                                err.out()));
    if (err || camera == nullptr) {
      const std::string m = err.message();
      camera.reset();
      throw IoError("aravis: cannot open camera '" + opt.device_id + "': " + m);
    }
    device = arv_camera_get_device(camera.get());
    control_lost->store(false);
    lost_handler = g_signal_connect_data(device, "control-lost", G_CALLBACK(on_control_lost),
                                         new LostFlag(control_lost), free_lost_flag,
                                         static_cast<GConnectFlags>(0));
    if (source_info.camera_id.empty()) {
      source_info.kind = "aravis";
      source_info.vendor = or_empty(arv_camera_get_vendor_name(camera.get(), err.out()));
      source_info.model = or_empty(arv_camera_get_model_name(camera.get(), err.out()));
      source_info.serial = or_empty(arv_camera_get_device_serial_number(camera.get(), err.out()));
      // The id we open by (and reopen by after a loss): Aravis' discovery id, e.g.
      // "Aravis-Fake-GV01"; arv_camera_get_device_id is only the device's own DeviceID.
      source_info.camera_id = "aravis:" + opt.device_id;
      err.clear();
    }
    if (arv_camera_is_gv_device(camera.get())) {
      if (!opt.packet_socket)
        arv_camera_gv_set_stream_options(camera.get(),
                                         ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
      if (opt.packet_size > 0)
        arv_camera_gv_set_packet_size(camera.get(), opt.packet_size, err.out());
      else
        arv_camera_gv_auto_packet_size(camera.get(), err.out());
      err.check("aravis: packet size");
      link.packet_size_bytes = static_cast<int>(arv_camera_gv_get_packet_size(camera.get(), err.out()));
      err.clear();
    }
    apply_settings();
  }

  // Everything the options and later calls asked for; after a reconnect too (a restarted
  // camera comes back with its defaults).
  void apply_settings() {
    GErr err;
    ArvCamera* c = camera.get();
    arv_camera_stop_acquisition(c, err.out());
    err.clear();  // not acquiring is fine
    if (!opt.pixel_format.empty()) {
      arv_camera_set_pixel_format_from_string(c, opt.pixel_format.c_str(), err.out());
      err.check("aravis: pixel format '" + opt.pixel_format + "'");
    }
    if (opt.width || opt.height) {
      gint x = 0, y = 0, w = 0, h = 0;
      arv_camera_get_region(c, &x, &y, &w, &h, err.out());
      err.check("aravis: get region");
      arv_camera_set_region(c, x, y, opt.width.value_or(w), opt.height.value_or(h), err.out());
      err.check("aravis: region " + std::to_string(opt.width.value_or(w)) + "x" +
                std::to_string(opt.height.value_or(h)));
    }
    arv_camera_set_acquisition_mode(c, ARV_ACQUISITION_MODE_CONTINUOUS, err.out());
    err.check("aravis: continuous acquisition");
    if (opt.frame_rate_hz > 0) {
      arv_camera_set_frame_rate(c, opt.frame_rate_hz, err.out());
      err.check("aravis: frame rate " + std::to_string(opt.frame_rate_hz) + " Hz");
    }
    if (trigger_mode) {
      arv_camera_set_trigger(c, "Software", err.out());
      err.check("aravis: software trigger");
    } else {
      arv_camera_clear_triggers(c, err.out());
      err.clear();  // cameras without triggers
    }
    if (exposure_requested_s > 0) write_exposure(exposure_requested_s);
    if (gain) {
      arv_camera_set_gain(c, *gain, err.out());
      err.check("aravis: gain " + std::to_string(*gain));
    }
    exposure_readback_s = arv_camera_get_exposure_time(c, err.out()) * 1e-6;
    err.clear();
    gain_readback = arv_camera_is_gain_available(c, nullptr) ? arv_camera_get_gain(c, err.out()) : 0;
    err.clear();
    link.exposure_readback_s = exposure_readback_s;

    const ArvPixelFormat pf = arv_camera_get_pixel_format(c, err.out());
    err.check("aravis: pixel format");
    auto m = map_aravis_pixel_format(pf);
    if (!m)
      throw InvalidArgument("aravis: camera pixel format '" +
                            or_empty(arv_camera_get_pixel_format_as_string(c, nullptr)) +
                            "' is not one skyshade carries without loss");
    mapping = *m;
  }

  void write_exposure(double exposure_s) {
    GErr err;
    arv_camera_set_exposure_time(camera.get(), exposure_s * 1e6, err.out());
    err.check("aravis: exposure " + std::to_string(exposure_s) + " s");
    exposure_readback_s = arv_camera_get_exposure_time(camera.get(), err.out()) * 1e-6;
    err.check("aravis: exposure read-back");
    link.exposure_readback_s = exposure_readback_s;
  }

  void start_stream() {
    GErr err;
    const guint payload = arv_camera_get_payload(camera.get(), err.out());
    err.check("aravis: payload size");
    stream.reset(arv_camera_create_stream(camera.get(), nullptr, nullptr, err.out()));
    if (err || stream == nullptr) {
      const std::string m = err.message();
      stream.reset();
      throw IoError("aravis: cannot create stream for '" + source_info.camera_id + "': " + m);
    }
    if (ARV_IS_GV_STREAM(stream.get())) {
      set_property_if_present(stream.get(), "socket-buffer",
                              opt.socket_buffer_auto ? ARV_GV_STREAM_SOCKET_BUFFER_AUTO
                                                     : ARV_GV_STREAM_SOCKET_BUFFER_FIXED);
      if (!opt.socket_buffer_auto && opt.socket_buffer_bytes > 0)
        set_property_if_present(stream.get(), "socket-buffer-size", opt.socket_buffer_bytes);
      set_property_if_present(stream.get(), "packet-resend",
                              opt.packet_resend ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS
                                                : ARV_GV_STREAM_PACKET_RESEND_NEVER);
      set_property_if_present(stream.get(), "packet-timeout",
                              static_cast<guint>(opt.packet_timeout.count()));
      set_property_if_present(stream.get(), "frame-retention",
                              static_cast<guint>(opt.frame_retention.count()));
    }
    for (int i = 0; i < opt.n_buffers; ++i)
      arv_stream_push_buffer(stream.get(), arv_buffer_new_allocate(payload));
    arv_camera_start_acquisition(camera.get(), err.out());
    err.check("aravis: start acquisition");
    connected = true;
    link.connected = true;
    last_activity_ns = monotonic_now_ns();
    trigger_pending_since_ns = 0;
  }

  void fold_stream_stats() {
    if (stream && ARV_IS_GV_STREAM(stream.get())) {
      guint64 resent = 0, missing = 0;
      arv_gv_stream_get_statistics(ARV_GV_STREAM(stream.get()), &resent, &missing);
      base_resent += resent;
      base_missing += missing;
    }
  }

  // graceful: the camera is there (stop acquisition, release it here). Otherwise the objects
  // are released on a reaper thread: finalising an ArvGvDevice whose camera is gone blocks for
  // about 10 s (GVCP retries to leave control, the heartbeat thread's retry loop), and a lost
  // camera must be reported and reopened at once.
  void close(bool graceful) {
    if (stream) {
      if (graceful && camera) {
        GErr err;
        arv_camera_stop_acquisition(camera.get(), err.out());
      }
      fold_stream_stats();
    }
    if (device != nullptr && lost_handler != 0) g_signal_handler_disconnect(device, lost_handler);
    lost_handler = 0;
    device = nullptr;
    if (graceful) {
      stream.reset();  // stops the receive thread and frees its buffers
      camera.reset();
    } else if (stream || camera) {
      reapers.emplace_back([s = std::move(stream), c = std::move(camera)]() mutable {
        s.reset();
        c.reset();
      });
    }
    connected = false;
    link.connected = false;
  }

  void join_reapers() {
    for (auto& t : reapers)
      if (t.joinable()) t.join();
    reapers.clear();
  }

  void declare_lost(const std::string& why) {
    const std::int64_t now = monotonic_now_ns();
    ++link.losses;
    link.last_loss_host_ns = now;
    lost_since_ns = now;
    backoff_ns = to_ns(opt.reconnect_initial_backoff);
    next_attempt_ns = now + backoff_ns;
    link.failures_since_loss = 0;
    close(false);  // returns at once: the release runs on a reaper thread
    emit(AravisEvent::Lost, source_info.camera_id + ": " + why);
  }

  bool try_reconnect() {
    ++link.reconnect_attempts;
    try {
      open();
      if (running) start_stream();
      ++stats.reconnects;
      link.failures_since_loss = 0;
      have_raw = false;  // a restarted camera restarts its block ids; sequence continues
      const std::int64_t now = monotonic_now_ns();
      link.last_reconnect_s = static_cast<double>(now - lost_since_ns) * 1e-9;
      emit(AravisEvent::Reconnected, source_info.camera_id + " after " +
                                         std::to_string(link.last_reconnect_s) + " s");
      return true;
    } catch (const Error& e) {
      close(false);
      ++link.reconnect_failures;
      ++link.failures_since_loss;
      const std::int64_t now = monotonic_now_ns();
      backoff_ns = std::min(backoff_ns * 2, to_ns(opt.reconnect_max_backoff));
      next_attempt_ns = now + backoff_ns;
      emit(AravisEvent::ReconnectFailed, e.what());
      return false;
    }
  }

  std::uint64_t next_sequence(std::uint64_t raw) {
    // Block id 0 is invalid in GigE Vision: a damaged buffer whose leader never came. It gets
    // the next number but moves nothing, so it cannot fake a wrap or a gap.
    if (raw == 0) return have_seq ? last_seq + 1 : 0;
    if (have_raw && raw < last_raw) {
      if (last_raw - raw > 32768 && last_raw <= 0xffff) {
        raw_epoch += 0xffff;  // 16-bit block id wrapped (0 is never used)
      } else {
        return raw + raw_epoch + seq_offset;  // a late (reordered) buffer: no gap, no state
      }
    } else if (have_raw && raw - last_raw > 32768 && raw_epoch >= 0xffff) {
      return raw + raw_epoch - 0xffff + seq_offset;  // late buffer from before the last wrap
    }
    std::uint64_t unwrapped = raw + raw_epoch;
    if (!have_raw) {
      raw_epoch = 0;
      unwrapped = raw;
      // First frame after open/reconnect: continue after the last sequence we handed out.
      seq_offset = have_seq ? last_seq + 1 - raw : 0;
    }
    have_raw = true;
    last_raw = raw;
    const std::uint64_t seq = unwrapped + seq_offset;
    if (have_seq && seq > last_seq + 1) stats.sequence_gaps += seq - last_seq - 1;
    have_seq = true;
    last_seq = std::max(last_seq, seq);
    return seq;
  }

  Frame convert(ArvBuffer* b) {
    Frame f;
    f.camera_id = source_info.camera_id;
    f.exposure_requested_s = exposure_requested_s;
    f.exposure_readback_s = exposure_readback_s;
    f.gain_db = gain_readback;
    const std::int64_t mono = monotonic_now_ns(), wall = wall_now_ns();
    const auto sys = static_cast<std::int64_t>(arv_buffer_get_system_timestamp(b));
    f.t.device_ns = static_cast<std::int64_t>(arv_buffer_get_timestamp(b));
    // Aravis' system timestamp is CLOCK_REALTIME at the frame's first packet; carry it over to
    // the monotonic clock with the offset between the two clocks now.
    if (sys > 0 && sys <= wall) {
      f.t.wall_ns = sys;
      f.t.host_monotonic_ns = mono - (wall - sys);
    } else {
      f.t.wall_ns = wall;
      f.t.host_monotonic_ns = mono;
    }
    f.sequence = next_sequence(arv_buffer_get_frame_id(b));
    f.format = mapping.format;
    f.bits_per_sample = mapping.bits_per_sample;

    const ArvBufferStatus st = arv_buffer_get_status(b);
    switch (st) {
      case ARV_BUFFER_STATUS_SUCCESS: f.status = FrameStatus::Good; break;
      case ARV_BUFFER_STATUS_TIMEOUT: f.status = FrameStatus::Timeout; break;
      case ARV_BUFFER_STATUS_SIZE_MISMATCH:
        f.status = FrameStatus::Corrupt;
        ++link.frames_size_mismatch;
        break;
      default: f.status = FrameStatus::Incomplete; break;  // missing packets, wrong id, aborted
    }
    if (f.status == FrameStatus::Good) fill_image(b, f);
    switch (f.status) {
      case FrameStatus::Good: ++stats.frames_good; break;
      case FrameStatus::Incomplete: ++stats.frames_incomplete; break;
      case FrameStatus::Timeout: ++stats.frames_timeout; break;
      case FrameStatus::Corrupt: ++stats.frames_corrupt; break;
    }
    return f;
  }

  // Copies the image out of a complete buffer, dropping line padding and unpacking 12-bit
  // packed data. A payload that disagrees with its own header is Corrupt, never Good.
  void fill_image(ArvBuffer* b, Frame& f) {
    const ArvBufferPayloadType pt = arv_buffer_get_payload_type(b);
    if (pt != ARV_BUFFER_PAYLOAD_TYPE_IMAGE && pt != ARV_BUFFER_PAYLOAD_TYPE_EXTENDED_CHUNK_DATA &&
        pt != ARV_BUFFER_PAYLOAD_TYPE_CHUNK_DATA) {
      f.status = FrameStatus::Corrupt;
      return;
    }
    auto m = map_aravis_pixel_format(arv_buffer_get_image_pixel_format(b));
    const int w = arv_buffer_get_image_width(b), h = arv_buffer_get_image_height(b);
    size_t size = 0;
    const auto* data = static_cast<const std::uint8_t*>(arv_buffer_get_image_data(b, &size));
    if (!m || w <= 0 || h <= 0 || data == nullptr) {
      f.status = FrameStatus::Corrupt;
      return;
    }
    gint x_pad = 0, y_pad = 0;
    arv_buffer_get_image_padding(b, &x_pad, &y_pad);
    f.format = m->format;
    f.bits_per_sample = m->bits_per_sample;
    f.width = w;
    f.height = h;
    const auto npx = static_cast<std::size_t>(w) * static_cast<std::size_t>(h);
    if (m->packing != AravisFormatMapping::Packing::None) {
      const std::size_t need = (npx + 1) / 2 * 3;
      if (size < need || x_pad != 0) {
        f.status = FrameStatus::Corrupt;
        ++link.frames_size_mismatch;
        return;
      }
      f.data.resize(npx * 2);
      std::vector<std::uint16_t> px(npx);
      if (m->packing == AravisFormatMapping::Packing::Mono12Packed)
        unpack_mono12_packed(data, npx, px.data());
      else
        unpack_mono12p(data, npx, px.data());
      std::memcpy(f.data.data(), px.data(), npx * 2);  // little-endian host (x86-64, arm64)
      return;
    }
    const auto row = static_cast<std::size_t>(w) * static_cast<std::size_t>(bytes_per_pixel(m->format));
    const std::size_t stride = row + static_cast<std::size_t>(std::max(0, x_pad));
    if (size < stride * static_cast<std::size_t>(h - 1) + row) {
      f.status = FrameStatus::Corrupt;
      ++link.frames_size_mismatch;
      return;
    }
    f.data.resize(row * static_cast<std::size_t>(h));
    if (stride == row) {
      std::memcpy(f.data.data(), data, f.data.size());
    } else {
      for (int y = 0; y < h; ++y)
        std::memcpy(f.data.data() + row * static_cast<std::size_t>(y),
                    data + stride * static_cast<std::size_t>(y), row);
    }
  }
};

AravisSource::AravisSource(AravisOptions options) : impl_(std::make_unique<Impl>()) {
  options.validate();
  if (options.device_id.empty()) {
    // Pin "the first camera" to an id now, so a reconnect reopens the same one.
    const auto devices = list_aravis_devices();
    if (devices.empty()) throw IoError("aravis: no camera found (GigE Vision discovery, USB3)");
    options.device_id = devices.front().camera_id.substr(std::string("aravis:").size());
  }
  impl_->opt = std::move(options);
  impl_->exposure_requested_s = impl_->opt.exposure_s;
  impl_->gain = impl_->opt.gain;
  impl_->open();
}

AravisSource::~AravisSource() {
  try {
    impl_->close(impl_->connected);
  } catch (...) {  // a destructor must not throw; the camera is released either way
  }
  impl_->join_reapers();  // may wait for a lost camera's release (seconds)
}

SourceInfo AravisSource::info() const { return impl_->source_info; }

const AravisOptions& AravisSource::options() const { return impl_->opt; }

void AravisSource::start() {
  if (impl_->running) return;
  impl_->running = true;
  if (impl_->connected || impl_->camera) impl_->start_stream();
}

void AravisSource::stop() {
  if (!impl_->running) return;
  impl_->running = false;
  if (impl_->stream) {
    GErr err;
    if (impl_->camera) arv_camera_stop_acquisition(impl_->camera.get(), err.out());
    impl_->fold_stream_stats();
    impl_->stream.reset();
  }
}

std::optional<Frame> AravisSource::next(std::chrono::nanoseconds timeout) {
  Impl& d = *impl_;
  if (!d.running) throw IoError("aravis: next() on '" + d.source_info.camera_id + "' before start()");
  const std::int64_t deadline = monotonic_now_ns() + std::max<std::int64_t>(0, to_ns(timeout));
  constexpr std::int64_t kSlice = 20'000'000;  // re-check control-lost this often
  for (;;) {
    std::int64_t now = monotonic_now_ns();
    if (!d.connected) {
      const bool out_of_attempts = d.opt.give_up_after_attempts > 0 &&
                                   d.link.failures_since_loss >=
                                       static_cast<std::uint64_t>(d.opt.give_up_after_attempts);
      if (out_of_attempts || now - d.lost_since_ns > to_ns(d.opt.give_up_after))
        throw IoError("aravis: camera '" + d.source_info.camera_id + "' gone for " +
                      std::to_string((now - d.lost_since_ns) / 1000000) + " ms (" +
                      std::to_string(d.link.failures_since_loss) + " failed reconnect attempts)");
      if (now >= d.next_attempt_ns) {
        if (d.try_reconnect()) continue;
        now = monotonic_now_ns();
      }
      if (now >= deadline) return std::nullopt;
      const std::int64_t wait = std::min(deadline, d.next_attempt_ns) - now;
      if (wait > 0) std::this_thread::sleep_for(std::chrono::nanoseconds(wait));
      if (monotonic_now_ns() >= deadline) return std::nullopt;
      continue;
    }
    if (d.control_lost->load()) {
      d.declare_lost("control lost");
      continue;
    }
    const std::int64_t wait = std::clamp<std::int64_t>(deadline - now, 0, kSlice);
    ArvBuffer* b = arv_stream_timeout_pop_buffer(d.stream.get(), static_cast<guint64>(wait / 1000));
    if (b != nullptr) {
      d.last_activity_ns = monotonic_now_ns();
      d.trigger_pending_since_ns = 0;
      Frame f = d.convert(b);
      arv_stream_push_buffer(d.stream.get(), b);
      return f;
    }
    now = monotonic_now_ns();
    const std::int64_t lost_after = to_ns(d.opt.lost_after);
    const bool stalled = d.trigger_mode
                             ? d.trigger_pending_since_ns != 0 &&
                                   now - d.trigger_pending_since_ns > lost_after
                             : now - d.last_activity_ns > lost_after;
    if (stalled) {
      d.link.last_frame_before_loss_host_ns = d.last_activity_ns;
      d.declare_lost("no frame for " + std::to_string(lost_after / 1000000) + " ms");
      continue;
    }
    if (now >= deadline) return std::nullopt;
  }
}

bool AravisSource::set_exposure_s(double exposure_s) {
  if (!std::isfinite(exposure_s) || exposure_s <= 0)
    throw InvalidArgument("aravis: exposure " + std::to_string(exposure_s) + " s");
  impl_->exposure_requested_s = exposure_s;
  if (!impl_->camera) return true;  // lost: applied on reconnect
  if (!arv_camera_is_exposure_time_available(impl_->camera.get(), nullptr)) return false;
  impl_->write_exposure(exposure_s);
  return true;
}

bool AravisSource::set_gain_db(double gain) {
  if (!std::isfinite(gain)) throw InvalidArgument("aravis: gain " + std::to_string(gain));
  impl_->gain = gain;
  if (!impl_->camera) return true;
  if (!arv_camera_is_gain_available(impl_->camera.get(), nullptr)) return false;
  GErr err;
  arv_camera_set_gain(impl_->camera.get(), gain, err.out());
  err.check("aravis: gain " + std::to_string(gain));
  impl_->gain_readback = arv_camera_get_gain(impl_->camera.get(), err.out());
  err.clear();
  return true;
}

SourceStats AravisSource::stats() const {
  SourceStats s = impl_->stats;
  s.packets_lost = impl_->base_missing;
  if (impl_->stream && ARV_IS_GV_STREAM(impl_->stream.get())) {
    guint64 resent = 0, missing = 0;
    arv_gv_stream_get_statistics(ARV_GV_STREAM(impl_->stream.get()), &resent, &missing);
    s.packets_lost += missing;
  }
  return s;
}

AravisLinkStats AravisSource::link_stats() const {
  AravisLinkStats l = impl_->link;
  l.packets_resent = impl_->base_resent;
  if (impl_->stream && ARV_IS_GV_STREAM(impl_->stream.get())) {
    guint64 resent = 0, missing = 0;
    arv_gv_stream_get_statistics(ARV_GV_STREAM(impl_->stream.get()), &resent, &missing);
    l.packets_resent += resent;
  }
  return l;
}

bool AravisSource::set_software_trigger_mode(bool enabled) {
  Impl& d = *impl_;
  if (enabled == d.trigger_mode) return true;
  if (!d.camera) {
    d.trigger_mode = enabled;  // applied on reconnect
    return true;
  }
  GErr err;
  if (enabled && !arv_camera_is_software_trigger_supported(d.camera.get(), err.out()))
    return false;
  err.clear();
  // Trigger settings may only change while not acquiring on most cameras.
  const bool was_streaming = d.stream != nullptr;
  if (was_streaming) arv_camera_stop_acquisition(d.camera.get(), err.out());
  err.clear();
  if (enabled)
    arv_camera_set_trigger(d.camera.get(), "Software", err.out());
  else
    arv_camera_clear_triggers(d.camera.get(), err.out());
  if (err) return false;
  d.trigger_mode = enabled;
  if (was_streaming) {
    arv_camera_start_acquisition(d.camera.get(), err.out());
    err.check("aravis: restart acquisition");
    d.last_activity_ns = monotonic_now_ns();
  }
  return true;
}

bool AravisSource::software_trigger_mode() const { return impl_->trigger_mode; }

void AravisSource::trigger() {
  Impl& d = *impl_;
  if (!d.trigger_mode || !d.camera) return;
  GErr err;
  arv_camera_software_trigger(d.camera.get(), err.out());
  if (err) {
    // A trigger that cannot be sent is a lost camera in the making: let next() time it out.
    err.clear();
  }
  if (d.trigger_pending_since_ns == 0) d.trigger_pending_since_ns = monotonic_now_ns();
}

}  // namespace skyshade::capture
