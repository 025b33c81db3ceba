#include "skyshade/capture/open_source.hpp"

#include <linux/videodev2.h>

#include "skyshade/capture/replay.hpp"
#include "skyshade/capture/v4l2.hpp"
// @anchor open-source-aravis-include
#include "skyshade/capture/aravis_source.hpp"

namespace skyshade::capture {
namespace {

bool starts_with(const std::string& s, const char* prefix) { return s.rfind(prefix, 0) == 0; }

}  // namespace

std::unique_ptr<FrameSource> open_source(const std::string& spec, const OpenOptions& options) {
  if (starts_with(spec, "replay:")) {
    const std::string dir = spec.substr(7);
    if (dir.empty()) throw InvalidArgument("camera spec '" + spec + "': replay:DIR needs a directory");
    return std::make_unique<ReplaySource>(dir, options.replay);
  }
  V4l2Options v;
  v.width = options.width;
  v.height = options.height;
  v.pixel_format = options.pixel_format;
  if (starts_with(spec, "v4l2:")) {
    const std::string dev = spec.substr(5);
    if (dev.empty()) throw InvalidArgument("camera spec '" + spec + "': v4l2:/dev/videoN needs a device");
    auto s = std::make_unique<V4l2Source>(dev, v);
    if (options.exposure_s > 0) s->set_exposure_s(options.exposure_s);
    return s;
  }
  // @anchor open-source-aravis
  if (starts_with(spec, "aravis:")) {
    AravisOptions a;
    a.device_id = spec.substr(7);  // empty: the first camera found
    if (options.pixel_format) a.pixel_format = to_string(*options.pixel_format);
    if (options.width > 0) a.width = options.width;
    if (options.height > 0) a.height = options.height;
    a.exposure_s = options.exposure_s;
    return std::make_unique<AravisSource>(std::move(a));
  }
  if (starts_with(spec, "aravis:")) throw InvalidArgument("aravis source not built");
  throw InvalidArgument("camera spec '" + spec +
                        "': expected aravis:ID, v4l2:/dev/videoN or replay:DIR");
}

}  // namespace skyshade::capture
