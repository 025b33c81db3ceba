// Which V4L2 capture devices this machine has (skyshade cameras).
#include <fcntl.h>
#include <linux/videodev2.h>
#include <sys/ioctl.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>

#include "skyshade/base/unique_fd.hpp"
#include "skyshade/capture/v4l2.hpp"

namespace skyshade::capture {
namespace {

std::string fourcc_text(std::uint32_t f) {
  std::string s;
  for (int i = 0; i < 4; ++i) {
    const char c = static_cast<char>((f >> (8 * i)) & 0xff);
    if (c != ' ' && c != 0) s += c;
  }
  return s;
}

// The V4L2 formats skyshade's V4L2 source carries without loss (docs/CAPTURE.md, "V4L2").
bool carried_fourcc(std::uint32_t f) {
  return f == V4L2_PIX_FMT_GREY || f == V4L2_PIX_FMT_Y16 || f == V4L2_PIX_FMT_YUYV ||
         f == V4L2_PIX_FMT_MJPEG;
}

}  // namespace

std::vector<V4l2Device> list_v4l2_devices() {
  std::vector<V4l2Device> out;
  std::error_code ec;
  std::vector<std::string> nodes;
  for (const auto& e : std::filesystem::directory_iterator("/dev", ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind("video", 0) == 0) nodes.push_back(e.path().string());
  }
  std::sort(nodes.begin(), nodes.end());
  for (const auto& path : nodes) {
    V4l2Device d;
    d.info.camera_id = "v4l2:" + path;
    d.info.kind = "v4l2";
    d.info.protocol = "V4L2";
    d.info.address = path;
    const UniqueFd fd(::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC));
    if (!fd) {
      d.problem = std::string("open: ") + std::strerror(errno);
      out.push_back(std::move(d));
      continue;
    }
    v4l2_capability cap{};
    if (::ioctl(fd.get(), VIDIOC_QUERYCAP, &cap) != 0) {
      d.problem = std::string("VIDIOC_QUERYCAP: ") + std::strerror(errno);
      out.push_back(std::move(d));
      continue;
    }
    const std::uint32_t caps =
        (cap.capabilities & V4L2_CAP_DEVICE_CAPS) != 0 ? cap.device_caps : cap.capabilities;
    if ((caps & V4L2_CAP_VIDEO_CAPTURE) == 0 || (caps & V4L2_CAP_STREAMING) == 0) {
      continue;
    }
    d.info.vendor = reinterpret_cast<const char*>(cap.driver);
    d.info.model = reinterpret_cast<const char*>(cap.card);
    d.info.serial = reinterpret_cast<const char*>(cap.bus_info);
    for (std::uint32_t i = 0;; ++i) {
      v4l2_fmtdesc f{};
      f.index = i;
      f.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      if (::ioctl(fd.get(), VIDIOC_ENUM_FMT, &f) != 0) break;
      std::string s = fourcc_text(f.pixelformat);
      if (carried_fourcc(f.pixelformat)) s += "*";
      d.formats.push_back(s);
    }
    out.push_back(std::move(d));
  }
  return out;
}

}  // namespace skyshade::capture
