#include "skyshade/capture/open_source.hpp"

#include <linux/videodev2.h>

#include "skyshade/capture/replay.hpp"
#include "skyshade/capture/v4l2.hpp"
// @anchor open-source-aravis-include
#include "skyshade/capture/aravis_source.hpp"

namespace skyshade::capture {
namespace {

bool starts_with(const std::string& s, const char* prefix) { return s.rfind(prefix, 0) == 0; }

// Keeps the fake device alive as long as the source that uses it.
class FakeV4l2Source : public V4l2Source {
 public:
  FakeV4l2Source(const std::shared_ptr<FakeUvcDevice>& dev, const std::string& path, V4l2Options o)
      : V4l2Source(path, std::move(o), dev), dev_(dev) {}

 private:
  std::shared_ptr<FakeUvcDevice> dev_;
};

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
  if (starts_with(spec, "v4l2-fake:")) {
    FakeUvcConfig c;
    const std::string size = spec.substr(10);
    if (!size.empty()) {
      int w = 0;
      int h = 0;
      int lag = -1;
      char tail = 0;
      const int n = std::sscanf(size.c_str(), "%dx%d:lag=%d%c", &w, &h, &lag, &tail);
      if ((n != 2 && n != 3) || w <= 0 || h <= 0 || (n == 3 && (lag < 0 || lag > 32)) ||
          (n == 2 && size.find(':') != std::string::npos))
        throw InvalidArgument("camera spec '" + spec + "': expected v4l2-fake:WIDTHxHEIGHT[:lag=N], N in 0..32");
      c.exposure_lag_frames = lag;
      c.width = w;
      c.height = h;
    }
    if (options.width > 0) c.width = options.width;
    if (options.height > 0) c.height = options.height;
    c.path = "/dev/video-fake0";
    auto dev = std::make_shared<FakeUvcDevice>(c);
    auto s = std::make_unique<FakeV4l2Source>(dev, c.path, v);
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
