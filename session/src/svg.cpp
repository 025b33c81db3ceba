#include "skyshade/session/svg.hpp"

#include <cerrno>
#include <cstring>
#include <sstream>

#include "skyshade/base/write_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::session {

Svg::Svg(double width, double height) : width_(width), height_(height) { body_.precision(6); }

static std::string points_attr(const std::vector<std::pair<double, double>>& points) {
  std::ostringstream s;
  s.precision(7);
  for (const auto& [x, y] : points) s << x << ',' << y << ' ';
  return s.str();
}

void Svg::polygon(const std::vector<std::pair<double, double>>& p, const std::string& style) {
  body_ << "<polygon points=\"" << points_attr(p) << "\" style=\"" << style << "\"/>\n";
}
void Svg::polyline(const std::vector<std::pair<double, double>>& p, const std::string& style) {
  body_ << "<polyline points=\"" << points_attr(p) << "\" style=\"fill:none;" << style << "\"/>\n";
}
void Svg::circle(double x, double y, double r, const std::string& style) {
  body_ << "<circle cx=\"" << x << "\" cy=\"" << y << "\" r=\"" << r << "\" style=\"" << style << "\"/>\n";
}
void Svg::text(double x, double y, const std::string& s, const std::string& style) {
  body_ << "<text x=\"" << x << "\" y=\"" << y << "\" style=\"font-family:sans-serif;" << style << "\">"
        << s << "</text>\n";
}
void Svg::rect(double x, double y, double w, double h, const std::string& style) {
  body_ << "<rect x=\"" << x << "\" y=\"" << y << "\" width=\"" << w << "\" height=\"" << h
        << "\" style=\"" << style << "\"/>\n";
}

void Svg::save(const std::string& path) const {
  std::ostringstream out;
  out << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" width=\""
      << width_ << "\" height=\"" << height_ << "\" viewBox=\"0 0 " << width_ << ' ' << height_
      << "\">\n<rect width=\"100%\" height=\"100%\" style=\"fill:white\"/>\n"
      << body_.str() << "</svg>\n";
  write_file_replacing(path, out.str(), "plot");
}

}  // namespace skyshade::session
