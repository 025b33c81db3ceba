#include "skyshade/luminance/image.hpp"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "skyshade/base/parse_number.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::luminance {

Image16 read_image16(const std::string& path) {
  if (!std::filesystem::exists(path)) throw IoError("cannot open image '" + path + "': no such file");
  cv::Mat m;
  try {
    m = cv::imread(path, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& e) {
    throw ParseError("cannot decode image '" + path + "': " + e.what());
  }
  if (m.empty()) throw ParseError("cannot decode image '" + path + "' (corrupt or not an image)");
  if (m.channels() != 1 && m.channels() != 3)
    throw ParseError("image '" + path + "' has " + std::to_string(m.channels()) + " channels (1 or 3 expected)");
  if (m.depth() == CV_8U) {
    m.convertTo(m, CV_16U);  // widened, values unchanged
  } else if (m.depth() != CV_16U) {
    throw ParseError("image '" + path + "' is not 8- or 16-bit unsigned (OpenCV depth " +
                     std::to_string(m.depth()) + ")");
  }
  if (m.channels() == 3) cv::cvtColor(m, m, cv::COLOR_BGR2RGB);
  Image16 image(m.cols, m.rows, m.channels());
  for (int y = 0; y < m.rows; ++y)
    std::memcpy(image.pixel(0, y), m.ptr<std::uint16_t>(y), sizeof(std::uint16_t) * m.cols * m.channels());
  return image;
}

void write_png16(const std::string& path, const Image16& image) {
  if (image.channels != 1 && image.channels != 3)
    throw InvalidArgument("write_png16: " + std::to_string(image.channels) + " channels");
  cv::Mat m(image.height, image.width, image.channels == 1 ? CV_16UC1 : CV_16UC3,
            const_cast<std::uint16_t*>(image.data.data()));
  // A fresh Mat for the BGR copy: converting into one that shares m's buffer would swap the
  // caller's (const) pixels in place.
  cv::Mat out;
  if (image.channels == 3) cv::cvtColor(m, out, cv::COLOR_RGB2BGR);
  else out = m;
  bool ok = false;
  try {
    ok = cv::imwrite(path, out, {cv::IMWRITE_PNG_COMPRESSION, 1});
  } catch (const cv::Exception& e) {
    throw IoError("cannot write '" + path + "': " + e.what());
  }
  if (!ok) throw IoError("cannot write '" + path + "'");
}

std::vector<BracketFrame> read_bracket_csv(const std::string& csv_path) {
  std::istringstream in(read_regular_file(csv_path, 16u << 20, "bracket"));  // a line per exposure
  const std::filesystem::path base = std::filesystem::path(csv_path).parent_path();
  std::string line;
  if (!std::getline(in, line)) throw ParseError(csv_path + ": empty bracket file");
  if (!line.empty() && line.back() == '\r') line.pop_back();
  const bool with_gain = line == "path,exposure_s,gain";
  if (line != "path,exposure_s" && !with_gain)
    throw ParseError(csv_path + ": header must be 'path,exposure_s' (or 'path,exposure_s,gain'), got '" + line + "'");
  std::vector<BracketFrame> frames;
  long line_number = 1;
  while (std::getline(in, line)) {
    ++line_number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    std::stringstream fields(line);
    std::string path, exposure, gain;
    std::getline(fields, path, ',');
    std::getline(fields, exposure, ',');
    if (with_gain) std::getline(fields, gain, ',');
    const std::string where = csv_path + " line " + std::to_string(line_number) + ": ";
    auto number = [&](const std::string& text, const char* what) {
      const double v = base::parse_decimal(text, where + what);
      if (!(v > 0)) throw ParseError(where + what + " must be a positive number, got '" + text + "'");
      return v;
    };
    BracketFrame f;
    f.exposure_s = number(exposure, "exposure_s");
    if (with_gain) f.gain = number(gain, "gain");
    f.path = (base / path).string();
    f.image = read_image16(f.path);
    frames.push_back(std::move(f));
  }
  if (frames.empty()) throw ParseError(csv_path + ": the bracket lists no images");
  std::sort(frames.begin(), frames.end(),
            [](const BracketFrame& a, const BracketFrame& b) { return a.exposure_s * a.gain < b.exposure_s * b.gain; });
  std::set<double> seen;
  for (const auto& f : frames) {
    if (f.image.width != frames[0].image.width || f.image.height != frames[0].image.height ||
        f.image.channels != frames[0].image.channels)
      throw InvalidArgument(csv_path + ": '" + f.path + "' is " + std::to_string(f.image.width) + "x" +
                            std::to_string(f.image.height) + "x" + std::to_string(f.image.channels) +
                            ", unlike '" + frames[0].path + "'");
    if (!seen.insert(f.exposure_s * f.gain).second)
      throw InvalidArgument(csv_path + ": two frames with the same exposure x gain " +
                            format_value(f.exposure_s * f.gain));
  }
  return frames;
}

void write_bracket(const std::string& dir, const std::vector<BracketFrame>& frames) {
  std::filesystem::create_directories(dir);
  std::ofstream csv(dir + "/bracket.csv");
  if (!csv) throw IoError("cannot write '" + dir + "/bracket.csv'");
  const bool with_gain = std::any_of(frames.begin(), frames.end(), [](const BracketFrame& f) { return f.gain != 1; });
  csv << (with_gain ? "path,exposure_s,gain\n" : "path,exposure_s\n");
  csv.precision(17);
  for (std::size_t k = 0; k < frames.size(); ++k) {
    const std::string name = "frame_" + std::to_string(k) + ".png";
    write_png16(dir + "/" + name, frames[k].image);
    csv << name << ',' << frames[k].exposure_s;
    if (with_gain) csv << ',' << frames[k].gain;
    csv << '\n';
  }
  if (!csv) throw IoError("error writing '" + dir + "/bracket.csv'");
}

}  // namespace skyshade::luminance
