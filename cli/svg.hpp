#pragma once
// Minimal SVG writing for reports a person would rather look at than read.
#include <sstream>
#include <string>
#include <vector>

namespace skyshade::cli {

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

}  // namespace skyshade::cli
