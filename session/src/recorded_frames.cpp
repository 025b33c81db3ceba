// Frames as the loop's inputs, and the images it writes (OpenCV: decode, convert, encode).
#include "skyshade/session/recorded_frames.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "skyshade/error.hpp"

namespace skyshade::session {

// The colour filter array a raw pixel format implies ("none" for mono and RGB).
std::string cfa_of(capture::PixelFormat f) {
  switch (f) {
    case capture::PixelFormat::BayerRG8: case capture::PixelFormat::BayerRG16: return "RGGB";
    case capture::PixelFormat::BayerGR8: case capture::PixelFormat::BayerGR16: return "GRBG";
    case capture::PixelFormat::BayerGB8: case capture::PixelFormat::BayerGB16: return "GBRG";
    case capture::PixelFormat::BayerBG8: case capture::PixelFormat::BayerBG16: return "BGGR";
    default: return "none";
  }
}

// A recorded frame as one exposure of a bracket (raw values kept: 8-bit widened, 16-bit as is).
luminance::BracketFrame bracket_frame_of(const capture::Frame& f) {
  luminance::BracketFrame b;
  b.exposure_s = f.exposure_readback_s > 0 ? f.exposure_readback_s : f.exposure_requested_s;
  b.gain = std::pow(10.0, f.gain_db / 20);
  b.path = f.camera_id + "#" + std::to_string(f.sequence);
  const int bpp = capture::bytes_per_pixel(f.format);
  const bool rgb = f.format == capture::PixelFormat::Rgb8;
  if (f.format == capture::PixelFormat::Mjpeg || f.format == capture::PixelFormat::Yuyv)
    throw InvalidArgument("frame " + b.path + ": " + capture::to_string(f.format) +
                          " is not raw sensor data; a sky camera must record mono, Bayer or RGB");
  const std::size_t n = static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height);
  if (f.width <= 0 || f.height <= 0 || f.data.size() != n * static_cast<std::size_t>(bpp))
    throw InvalidArgument("frame " + b.path + ": " + std::to_string(f.data.size()) + " bytes for " +
                          std::to_string(f.width) + "x" + std::to_string(f.height) + " " + capture::to_string(f.format));
  b.image = luminance::Image16(f.width, f.height, rgb ? 3 : 1);
  if (bpp == 2) {
    for (std::size_t p = 0; p < n; ++p)
      b.image.data[p] = static_cast<std::uint16_t>(f.data[2 * p] | (f.data[2 * p + 1] << 8));
  } else {
    for (std::size_t p = 0; p < f.data.size(); ++p) b.image.data[p] = f.data[p];
  }
  return b;
}

// A recorded HMD frame as RGB: MJPEG decoded, RGB8 as is, Mono8 repeated. InvalidArgument for
// what cannot be a view (wrong size for the lens model, an undecodable JPEG, other formats).
runtime::RgbImage rgb_of(const capture::Frame& f, int width, int height) {
  runtime::RgbImage out;
  const std::string what = f.camera_id + "#" + std::to_string(f.sequence);
  cv::Mat rgb;
  if (f.format == capture::PixelFormat::Mjpeg) {
    cv::Mat bgr;
    try {
      bgr = cv::imdecode(cv::Mat(1, static_cast<int>(f.data.size()), CV_8UC1, const_cast<std::uint8_t*>(f.data.data())),
                         cv::IMREAD_COLOR);
    } catch (const cv::Exception& e) {
      throw InvalidArgument("frame " + what + ": JPEG not decodable: " + e.what());
    }
    if (bgr.empty()) throw InvalidArgument("frame " + what + ": JPEG not decodable");
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  } else if (f.format == capture::PixelFormat::Yuyv) {
    if (f.data.size() != static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height) * 2)
      throw InvalidArgument("frame " + what + ": " + std::to_string(f.data.size()) + " bytes for its size");
    const cv::Mat m(f.height, f.width, CV_8UC2, const_cast<std::uint8_t*>(f.data.data()));
    cv::cvtColor(m, rgb, cv::COLOR_YUV2RGB_YUY2);
  } else if (f.format == capture::PixelFormat::Mono16) {
    // The sensor's value in the low bits_per_sample bits: its top 8 bits as the grey view.
    if (f.data.size() != static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height) * 2)
      throw InvalidArgument("frame " + what + ": " + std::to_string(f.data.size()) + " bytes for its size");
    const int shift = std::clamp(f.bits_per_sample > 0 ? f.bits_per_sample - 8 : 8, 0, 8);
    cv::Mat g(f.height, f.width, CV_8UC1);
    for (std::size_t p = 0; p < g.total(); ++p)
      g.data[p] = static_cast<std::uint8_t>(std::min(255, (f.data[2 * p] | (f.data[2 * p + 1] << 8)) >> shift));
    cv::cvtColor(g, rgb, cv::COLOR_GRAY2RGB);
  } else if (f.format == capture::PixelFormat::Rgb8 || f.format == capture::PixelFormat::Mono8) {
    const int channels = f.format == capture::PixelFormat::Rgb8 ? 3 : 1;
    if (f.data.size() != static_cast<std::size_t>(f.width) * static_cast<std::size_t>(f.height) * static_cast<std::size_t>(channels))
      throw InvalidArgument("frame " + what + ": " + std::to_string(f.data.size()) + " bytes for its size");
    const cv::Mat m(f.height, f.width, channels == 3 ? CV_8UC3 : CV_8UC1, const_cast<std::uint8_t*>(f.data.data()));
    if (channels == 3) rgb = m.clone();
    else cv::cvtColor(m, rgb, cv::COLOR_GRAY2RGB);
  } else {
    throw InvalidArgument("frame " + what + ": " + capture::to_string(f.format) + " is not an HMD view format (MJPEG, YUYV, RGB8, Mono8, Mono16)");
  }
  if (rgb.cols != width || rgb.rows != height)
    throw InvalidArgument("frame " + what + " is " + std::to_string(rgb.cols) + "x" + std::to_string(rgb.rows) +
                          ", the HMD model's imager " + std::to_string(width) + "x" + std::to_string(height));
  out.width = rgb.cols, out.height = rgb.rows;
  out.rgb.assign(rgb.data, rgb.data + rgb.total() * 3);
  return out;
}

void write_alpha_exr(const std::string& path, const runtime::PlaneImage& image) {
  // Some OpenCV builds gate EXR behind this variable; Debian's does not, but it costs nothing.
  ::setenv("OPENCV_IO_ENABLE_OPENEXR", "1", 0);
  const cv::Mat unorm(image.rows, image.columns, CV_16UC3, const_cast<std::uint16_t*>(image.alpha_unorm16.data()));
  cv::Mat rgb, bgr;
  unorm.convertTo(rgb, CV_32F, 1.0 / double(runtime::PlaneImage::kUnorm));  // the file keeps float alpha
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  bool ok = false;
  try {
    ok = cv::imwrite(path, bgr, {cv::IMWRITE_EXR_TYPE, cv::IMWRITE_EXR_TYPE_FLOAT});
  } catch (const cv::Exception& e) {
    throw IoError("cannot write '" + path + "': " + e.what());
  }
  if (!ok) throw IoError("cannot write '" + path + "' (OpenCV imwrite failed)");
}

void write_png(const std::string& path, const runtime::RgbImage& im) {
  const cv::Mat rgb(im.height, im.width, CV_8UC3, const_cast<std::uint8_t*>(im.rgb.data()));
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  bool ok = false;
  try {
    ok = cv::imwrite(path, bgr, {cv::IMWRITE_PNG_COMPRESSION, 1});
  } catch (const cv::Exception& e) {
    throw IoError("cannot write '" + path + "': " + e.what());
  }
  if (!ok) throw IoError("cannot write '" + path + "'");
}

}  // namespace skyshade::session
