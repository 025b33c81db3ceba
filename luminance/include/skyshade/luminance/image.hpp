#pragma once
// Images the luminance module passes around. Row-major, channels interleaved (RGB order), pixel
// (0,0) is the centre of the top-left pixel (docs/CONVENTIONS.md).
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace skyshade::luminance {

template <typename T>
struct Image {
  int width = 0;
  int height = 0;
  int channels = 0;  // 1 (mono) or 3 (RGB)
  std::vector<T> data;

  Image() = default;
  Image(int w, int h, int c, T fill = T{})
      : width(w), height(h), channels(c), data(static_cast<std::size_t>(w) * h * c, fill) {}
  std::size_t pixel_count() const { return static_cast<std::size_t>(width) * height; }
  T* pixel(int x, int y) { return data.data() + (static_cast<std::size_t>(y) * width + x) * channels; }
  const T* pixel(int x, int y) const {
    return data.data() + (static_cast<std::size_t>(y) * width + x) * channels;
  }
  bool empty() const { return data.empty(); }
};

using ImageF = Image<float>;         // linear radiance (cd/m^2 per channel once calibrated)
using Image16 = Image<std::uint16_t>;  // raw sensor values (DN), 8..16 significant bits

// 16-bit (or 8-bit, widened) PNG/TIFF through OpenCV; BGR is reordered to RGB.
// Throws IoError (cannot open) or ParseError (not an image, or not 1/3 channels).
Image16 read_image16(const std::string& path);
// Writes a 16-bit PNG losslessly (OpenCV). Throws IoError.
void write_png16(const std::string& path, const Image16& image);

// One exposure of a bracket.
struct BracketFrame {
  Image16 image;
  double exposure_s = 0;  // > 0
  double gain = 1;        // linear analogue gain (1 = base)
  std::string path;       // where it was read from, for messages
};

// Reads BRACKET.csv: a header line `path,exposure_s` (optionally `,gain`), one row per image,
// paths relative to the CSV. Refuses missing files, non-positive or non-finite exposures,
// duplicate exposures, mismatched sizes and an empty bracket (InvalidArgument/IoError/ParseError).
// Frames come back sorted by exposure, shortest first.
std::vector<BracketFrame> read_bracket_csv(const std::string& csv_path);
// Writes frames as PNGs named frame_<k>.png beside a bracket.csv in dir. Throws IoError.
void write_bracket(const std::string& dir, const std::vector<BracketFrame>& frames);

}  // namespace skyshade::luminance
