#include "skyshade/capture/frame.hpp"

#include <array>
#include <utility>

#include "skyshade/error.hpp"

namespace skyshade::capture {
namespace {

constexpr std::array<std::pair<PixelFormat, const char*>, 13> kFormats = {{
    {PixelFormat::Mono8, "Mono8"},
    {PixelFormat::Mono16, "Mono16"},
    {PixelFormat::BayerRG8, "BayerRG8"},
    {PixelFormat::BayerGR8, "BayerGR8"},
    {PixelFormat::BayerGB8, "BayerGB8"},
    {PixelFormat::BayerBG8, "BayerBG8"},
    {PixelFormat::BayerRG16, "BayerRG16"},
    {PixelFormat::BayerGR16, "BayerGR16"},
    {PixelFormat::BayerGB16, "BayerGB16"},
    {PixelFormat::BayerBG16, "BayerBG16"},
    {PixelFormat::Rgb8, "RGB8"},
    {PixelFormat::Yuyv, "YUYV"},
    {PixelFormat::Mjpeg, "MJPEG"},
}};

constexpr std::array<std::pair<FrameStatus, const char*>, 4> kStatuses = {{
    {FrameStatus::Good, "good"},
    {FrameStatus::Incomplete, "incomplete"},
    {FrameStatus::Timeout, "timeout"},
    {FrameStatus::Corrupt, "corrupt"},
}};

}  // namespace

const char* to_string(PixelFormat format) {
  for (const auto& [f, name] : kFormats)
    if (f == format) return name;
  return "unknown";
}

PixelFormat pixel_format_from_string(const std::string& text) {
  for (const auto& [f, name] : kFormats)
    if (text == name) return f;
  throw InvalidArgument("unknown pixel format '" + text +
                        "' (Mono8, Mono16, BayerRG8..BayerBG16, RGB8, YUYV, MJPEG)");
}

int bytes_per_pixel(PixelFormat format) {
  switch (format) {
    case PixelFormat::Mono8:
    case PixelFormat::BayerRG8:
    case PixelFormat::BayerGR8:
    case PixelFormat::BayerGB8:
    case PixelFormat::BayerBG8:
      return 1;
    case PixelFormat::Mono16:
    case PixelFormat::BayerRG16:
    case PixelFormat::BayerGR16:
    case PixelFormat::BayerGB16:
    case PixelFormat::BayerBG16:
    case PixelFormat::Yuyv:
      return 2;
    case PixelFormat::Rgb8:
      return 3;
    case PixelFormat::Mjpeg:
      return 0;
  }
  return 0;
}

const char* to_string(FrameStatus status) {
  for (const auto& [s, name] : kStatuses)
    if (s == status) return name;
  return "unknown";
}

FrameStatus frame_status_from_string(const std::string& text) {
  for (const auto& [s, name] : kStatuses)
    if (text == name) return s;
  throw InvalidArgument("unknown frame status '" + text + "' (good, incomplete, timeout, corrupt)");
}

}  // namespace skyshade::capture
