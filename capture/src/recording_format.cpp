#include "recording_format.hpp"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <charconv>
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "skyshade/capture/crc32c.hpp"

namespace skyshade::capture::detail {

const char* const kIndexHeader =
    "#t_ns,file,sequence,format,width,height,bits_per_sample,exposure_requested_s,"
    "exposure_readback_s,gain_db,bracket_index,bracket_id,device_ns,host_monotonic_ns,wall_ns,"
    "status,bytes,crc32c,line_crc32c";

namespace {

std::vector<std::string> split(const std::string& line, char sep) {
  std::vector<std::string> out;
  std::size_t start = 0;
  for (;;) {
    const std::size_t p = line.find(sep, start);
    if (p == std::string::npos) {
      out.push_back(line.substr(start));
      return out;
    }
    out.push_back(line.substr(start, p - start));
    start = p + 1;
  }
}

template <typename T>
bool parse_int(const std::string& s, T& v, int base = 10) {
  if (s.empty()) return false;
  const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v, base);
  return ec == std::errc() && p == s.data() + s.size();
}

bool parse_double(const std::string& s, double& v) {
  if (s.empty()) return false;
  const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  return ec == std::errc() && p == s.data() + s.size();
}

bool is_16bit(PixelFormat f) { return bytes_per_pixel(f) == 2 && f != PixelFormat::Yuyv; }

}  // namespace

std::size_t expected_bytes(const Frame& frame) {
  if (frame.width <= 0 || frame.height <= 0) return 0;
  return static_cast<std::size_t>(frame.width) * static_cast<std::size_t>(frame.height) *
         static_cast<std::size_t>(bytes_per_pixel(frame.format));
}

std::string format_index_line(const std::string& file, const Frame& m, std::uint64_t bytes,
                              std::uint32_t crc) {
  const std::int64_t t_ns = m.t.wall_ns != 0 ? m.t.wall_ns : m.t.host_monotonic_ns;
  char buf[768];
  // %.17g: doubles come back bit for bit.
  const int n = std::snprintf(
      buf, sizeof buf,
      "%" PRId64 ",%s,%" PRIu64 ",%s,%d,%d,%d,%.17g,%.17g,%.17g,%d,%" PRIu64 ",%" PRId64 ",%" PRId64
      ",%" PRId64 ",%s,%" PRIu64 ",%08x,",
      t_ns, file.c_str(), m.sequence, to_string(m.format), m.width, m.height, m.bits_per_sample,
      m.exposure_requested_s, m.exposure_readback_s, m.gain_db, m.bracket_index, m.bracket_id,
      m.t.device_ns, m.t.host_monotonic_ns, m.t.wall_ns, to_string(m.status), bytes,
      static_cast<unsigned>(crc));
  std::string line(buf, static_cast<std::size_t>(n));
  char tail[16];
  std::snprintf(tail, sizeof tail, "%08x\n", static_cast<unsigned>(crc32c(line)));
  return line + tail;
}

std::string invalid_index_values(const IndexEntry& e, std::int64_t t_ns) {
  const Frame& m = e.meta;
  auto text = [](double v) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.17g", v);
    return std::string(buf);
  };
  // Exposures: 0 means unknown (Frame), anything else must be a real duration.
  if (!std::isfinite(m.exposure_requested_s) || m.exposure_requested_s < 0)
    return "exposure_requested_s " + text(m.exposure_requested_s) + " (must be finite and >= 0; 0 = unknown)";
  if (!std::isfinite(m.exposure_readback_s) || m.exposure_readback_s < 0)
    return "exposure_readback_s " + text(m.exposure_readback_s) + " (must be finite and >= 0; 0 = unknown)";
  if (m.bracket_index >= 0 && !(m.exposure_requested_s > 0) && !(m.exposure_readback_s > 0))
    return "exposure " + text(m.exposure_requested_s) + " s in bracket " + std::to_string(m.bracket_id) + " slot " +
           std::to_string(m.bracket_index) + " (a bracketed frame needs its exposure > 0)";
  if (m.bracket_index < -1) return "bracket_index " + std::to_string(m.bracket_index) + " (-1 or >= 0)";
  if (!std::isfinite(m.gain_db)) return "gain_db " + text(m.gain_db) + " (not finite)";
  // Uncompressed: no more bits than the format's sample holds; MJPEG: JPEG's 8, 12 or 16.
  const int max_bits = m.format == PixelFormat::Mjpeg ? 16 : 8 * (is_16bit(m.format) ? 2 : 1);
  if (m.bits_per_sample < 1 || m.bits_per_sample > max_bits)
    return "bits_per_sample " + std::to_string(m.bits_per_sample) + " (must be 1.." + std::to_string(max_bits) +
           " for " + to_string(m.format) + ")";
  if (m.width < 0 || m.height < 0)
    return "size " + std::to_string(m.width) + "x" + std::to_string(m.height) + " (negative)";
  if (m.t.device_ns < 0) return "device_ns " + std::to_string(m.t.device_ns) + " (negative)";
  if (m.t.host_monotonic_ns < 0) return "host_monotonic_ns " + std::to_string(m.t.host_monotonic_ns) + " (negative)";
  if (m.t.wall_ns < 0) return "wall_ns " + std::to_string(m.t.wall_ns) + " (negative)";
  const std::int64_t expect_t = m.t.wall_ns != 0 ? m.t.wall_ns : m.t.host_monotonic_ns;
  if (t_ns != expect_t)
    return "t_ns " + std::to_string(t_ns) + " is not the frame's " + (m.t.wall_ns != 0 ? "wall_ns " : "host_monotonic_ns ") +
           std::to_string(expect_t);
  if (m.status == FrameStatus::Good && (e.bytes == 0 || e.file.empty()))
    return "a good frame without data (bytes " + std::to_string(e.bytes) + ", file '" + e.file + "')";
  return {};
}

std::optional<IndexEntry> parse_index_line(const std::string& line, std::string& why, bool* torn) {
  if (torn) *torn = true;
  const std::size_t last_comma = line.rfind(',');
  if (last_comma == std::string::npos) {
    why = "not an index line";
    return std::nullopt;
  }
  std::uint32_t line_crc = 0;
  if (!parse_int(line.substr(last_comma + 1), line_crc, 16) ||
      line.size() - last_comma - 1 != 8) {
    why = "no line checksum";
    return std::nullopt;
  }
  const std::uint32_t actual = crc32c(std::string_view(line).substr(0, last_comma + 1));
  if (actual != line_crc) {
    why = "line checksum mismatch";
    return std::nullopt;
  }
  if (torn) *torn = false;  // the line is as the recorder wrote it: what follows is its content
  const auto f = split(line, ',');
  if (f.size() != kIndexFields) {
    why = "expected " + std::to_string(kIndexFields) + " fields, found " + std::to_string(f.size());
    return std::nullopt;
  }
  IndexEntry e;
  Frame& m = e.meta;
  std::int64_t t_ns = 0;
  bool ok = parse_int(f[0], t_ns) && parse_int(f[2], m.sequence) && parse_int(f[4], m.width) &&
            parse_int(f[5], m.height) && parse_int(f[6], m.bits_per_sample) &&
            parse_double(f[7], m.exposure_requested_s) &&
            parse_double(f[8], m.exposure_readback_s) && parse_double(f[9], m.gain_db) &&
            parse_int(f[10], m.bracket_index) && parse_int(f[11], m.bracket_id) &&
            parse_int(f[12], m.t.device_ns) && parse_int(f[13], m.t.host_monotonic_ns) &&
            parse_int(f[14], m.t.wall_ns) && parse_int(f[16], e.bytes) &&
            parse_int(f[17], e.crc32c, 16);
  if (!ok) {
    why = "malformed number";
    return std::nullopt;
  }
  try {
    m.format = pixel_format_from_string(f[3]);
    m.status = frame_status_from_string(f[15]);
  } catch (const Error& err) {
    why = err.what();
    return std::nullopt;
  }
  e.file = f[1];
  if (e.file.find('/') != std::string::npos || e.file == "." || e.file == "..") {
    why = "file name '" + e.file + "' leaves the data directory";
    return std::nullopt;
  }
  why = invalid_index_values(e, t_ns);
  if (!why.empty()) return std::nullopt;
  return e;
}

std::string frame_extension(const Frame& frame) {
  if (frame.format == PixelFormat::Mjpeg) return "jpg";
  if (frame.data.size() != expected_bytes(frame) || frame.data.empty()) return "bin";
  return "png";
}

std::vector<std::uint8_t> encode_frame_file(const Frame& frame, int png_compression) {
  const std::string ext = frame_extension(frame);
  if (ext != "png") return frame.data;  // MJPEG: the camera's bytes; odd sizes: raw
  const bool wide = is_16bit(frame.format);
  int cols = frame.width;
  int type = wide ? CV_16UC1 : CV_8UC1;
  if (frame.format == PixelFormat::Yuyv) cols = frame.width * 2;  // Y0 U Y1 V as 8-bit gray
  if (frame.format == PixelFormat::Rgb8) type = CV_8UC3;
  // 16-bit samples are little-endian in Frame::data; cv::Mat is host order (x86: the same) and
  // the PNG writer stores them big-endian as the format requires.
  cv::Mat view(frame.height, cols, type, const_cast<std::uint8_t*>(frame.data.data()));
  cv::Mat to_write = view;
  if (frame.format == PixelFormat::Rgb8) cv::cvtColor(view, to_write, cv::COLOR_RGB2BGR);
  std::vector<std::uint8_t> out;
  if (!cv::imencode(".png", to_write, out, {cv::IMWRITE_PNG_COMPRESSION, png_compression}))
    throw InvalidArgument("cannot encode a " + std::string(to_string(frame.format)) + " frame as PNG");
  return out;
}

bool decode_frame_file(const std::vector<std::uint8_t>& file, const std::string& ext,
                       const Frame& meta, std::vector<std::uint8_t>& data, std::string& why) {
  if (ext != "png") {
    data = file;
    return true;
  }
  cv::Mat img;
  try {
    img = cv::imdecode(file, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& e) {
    why = std::string("PNG decode failed: ") + e.what();
    return false;
  }
  if (img.empty()) {
    why = "PNG decode failed";
    return false;
  }
  const bool wide = is_16bit(meta.format);
  int cols = meta.format == PixelFormat::Yuyv ? meta.width * 2 : meta.width;
  int channels = meta.format == PixelFormat::Rgb8 ? 3 : 1;
  if (img.rows != meta.height || img.cols != cols || img.channels() != channels ||
      img.depth() != (wide ? CV_16U : CV_8U)) {
    why = "PNG is " + std::to_string(img.cols) + "x" + std::to_string(img.rows) + "x" +
          std::to_string(img.channels()) + ", index says " + std::to_string(meta.width) + "x" +
          std::to_string(meta.height) + " " + to_string(meta.format);
    return false;
  }
  if (channels == 3) cv::cvtColor(img, img, cv::COLOR_BGR2RGB);
  if (!img.isContinuous()) img = img.clone();
  const auto* p = img.ptr<std::uint8_t>();
  data.assign(p, p + img.total() * img.elemSize());
  return true;
}

}  // namespace skyshade::capture::detail
