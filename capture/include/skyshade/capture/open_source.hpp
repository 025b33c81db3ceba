#pragma once
// One place that turns a camera spec into a FrameSource (the CLI's --camera):
//   v4l2:/dev/videoN   a V4L2 (UVC) camera
//   replay:DIR         a recording (docs/CAPTURE.md)
//   aravis:ID          a GigE Vision / USB3 Vision camera (Aravis)
// The simulated cameras (v4l2-fake:) are opened by sim::open_source (sim/), which falls back to
// this one.
#include <chrono>
#include <memory>
#include <optional>
#include <string>

#include "skyshade/capture/frame.hpp"
#include "skyshade/capture/replay.hpp"

namespace skyshade::capture {

struct OpenOptions {
  int width = 0;   // 0: the device's own
  int height = 0;
  std::optional<PixelFormat> pixel_format;
  double exposure_s = 0;  // 0: leave as is
  ReplayOptions replay;
};

// Throws InvalidArgument for an unknown scheme or a bad spec, IoError when it cannot be opened.
std::unique_ptr<FrameSource> open_source(const std::string& spec, const OpenOptions& options = {});

}  // namespace skyshade::capture
