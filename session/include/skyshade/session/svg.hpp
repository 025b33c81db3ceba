#pragma once
// Minimal SVG writing for reports a person would rather look at than read.
#include <algorithm>
#include <cstddef>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

namespace skyshade::session {

class Svg {
 public:
  Svg(double width, double height);
  void polygon(const std::vector<std::pair<double, double>>& points, const std::string& style);
  void polyline(const std::vector<std::pair<double, double>>& points, const std::string& style);
  void circle(double x, double y, double r, const std::string& style);
  void text(double x, double y, const std::string& s, const std::string& style = "font-size:12px");
  void rect(double x, double y, double w, double h, const std::string& style);
  // Throws IoError.
  void save(const std::string& path) const;

 private:
  double width_, height_;
  std::ostringstream body_;
};

// Consecutive [begin, end) ranges that split n samples into at most max_bins bins of sizes that
// differ by at most one: a session's plots draw one element per bin, so that an hour of frames
// is a readable (and openable) chart of a few hundred elements, not one of a million.
inline std::vector<std::pair<std::size_t, std::size_t>> plot_bins(std::size_t n, std::size_t max_bins) {
  std::vector<std::pair<std::size_t, std::size_t>> bins;
  const std::size_t count = std::min(n, std::max<std::size_t>(max_bins, 1));
  bins.reserve(count);
  for (std::size_t b = 0; b < count; ++b) bins.emplace_back(b * n / count, (b + 1) * n / count);
  return bins;
}

// The plots' most bins: about one per pixel column of their 640-pixel-wide plot areas.
inline constexpr std::size_t kPlotMaxBins = 640;

}  // namespace skyshade::session
