// skyshade cameras: the Aravis (GigE Vision, USB3 Vision) and V4L2 cameras this machine reaches.
#include <fcntl.h>
#include <linux/videodev2.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/capture/aravis_source.hpp"

namespace skyshade::cli {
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

struct V4l2Device {
  capture::DeviceInfo info;
  std::vector<std::string> formats;  // fourccs the device offers; "*" marks ones we carry
  std::string problem;               // why it could not be queried ("" when fine)
};

// /dev/video* with VIDIOC_QUERYCAP: capture-capable nodes only (UVC cameras also expose a
// metadata node, which is not a camera).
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
    const int fd = ::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0) {
      d.problem = std::string("open: ") + std::strerror(errno);
      out.push_back(std::move(d));
      continue;
    }
    v4l2_capability cap{};
    if (::ioctl(fd, VIDIOC_QUERYCAP, &cap) != 0) {
      d.problem = std::string("VIDIOC_QUERYCAP: ") + std::strerror(errno);
      ::close(fd);
      out.push_back(std::move(d));
      continue;
    }
    const std::uint32_t caps =
        (cap.capabilities & V4L2_CAP_DEVICE_CAPS) != 0 ? cap.device_caps : cap.capabilities;
    if ((caps & V4L2_CAP_VIDEO_CAPTURE) == 0 || (caps & V4L2_CAP_STREAMING) == 0) {
      ::close(fd);
      continue;
    }
    d.info.vendor = reinterpret_cast<const char*>(cap.driver);
    d.info.model = reinterpret_cast<const char*>(cap.card);
    d.info.serial = reinterpret_cast<const char*>(cap.bus_info);
    for (std::uint32_t i = 0;; ++i) {
      v4l2_fmtdesc f{};
      f.index = i;
      f.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      if (::ioctl(fd, VIDIOC_ENUM_FMT, &f) != 0) break;
      std::string s = fourcc_text(f.pixelformat);
      if (carried_fourcc(f.pixelformat)) s += "*";
      d.formats.push_back(s);
    }
    ::close(fd);
    out.push_back(std::move(d));
  }
  return out;
}

}  // namespace

int run_cameras(const Argv& argv) {
  const Args args(argv, {}, {"json"});
  if (!args.positionals().empty()) throw UsageError("cameras takes no positional arguments");
  const auto aravis = capture::list_aravis_devices();
  const auto v4l2 = list_v4l2_devices();
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    nlohmann::ordered_json cams = nlohmann::ordered_json::array();
    auto base = [](const capture::DeviceInfo& d) {
      nlohmann::ordered_json c;
      c["camera"] = d.camera_id;
      c["kind"] = d.kind;
      c["protocol"] = d.protocol;
      c["vendor"] = d.vendor;
      c["model"] = d.model;
      c["serial"] = d.serial;
      c["address"] = d.address;
      return c;
    };
    for (const auto& d : aravis) cams.push_back(base(d));
    for (const auto& d : v4l2) {
      auto c = base(d.info);
      c["formats"] = d.formats;
      if (!d.problem.empty()) c["problem"] = d.problem;
      cams.push_back(c);
    }
    j["cameras"] = cams;
    j["aravis"] = aravis.size();
    j["v4l2"] = v4l2.size();
    std::cout << json_text(j) << "\n";
    return 0;
  }
  if (aravis.empty() && v4l2.empty()) {
    std::printf("no cameras: no GigE Vision or USB3 Vision device answered Aravis discovery, and\n"
                "no /dev/video* capture node exists\n");
    return 0;
  }
  for (const auto& d : aravis)
    std::printf("%-40s %-10s %s %s serial %s at %s\n", d.camera_id.c_str(), d.protocol.c_str(),
                d.vendor.c_str(), d.model.c_str(), d.serial.c_str(), d.address.c_str());
  for (const auto& d : v4l2) {
    if (!d.problem.empty()) {
      std::printf("%-40s V4L2       (%s)\n", d.info.camera_id.c_str(), d.problem.c_str());
      continue;
    }
    std::string fmts;
    for (const auto& f : d.formats) fmts += (fmts.empty() ? "" : ",") + f;
    std::printf("%-40s V4L2       %s (%s) %s formats %s\n", d.info.camera_id.c_str(),
                d.info.model.c_str(), d.info.vendor.c_str(), d.info.serial.c_str(), fmts.c_str());
  }
  if (!v4l2.empty()) std::printf("(* = a format skyshade captures without loss)\n");
  return 0;
}

}  // namespace skyshade::cli
