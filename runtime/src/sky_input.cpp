#include "skyshade/runtime/sky_input.hpp"

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/runtime/shading.hpp"

namespace skyshade::runtime {

SkyInput parse_sky_input(const std::string& text, const std::string& name) {
  using nlohmann::json;
  SkyInput in;
  in.frame = parse_sky(text, name);  // validates S and the sun; throws ParseError on bad JSON
  const std::string at = name + ": ";
  const json j = json::parse(text);  // parse_sky accepted it
  const std::size_t n = in.frame.S_rgb.size();
  try {
    if (j.contains("cells")) {
      for (const json& c : j["cells"]) {
        if (!c.is_object() || !c.contains("dir_enu"))
          throw ParseError(at + "cell " + std::to_string(in.cell_dir_enu.size()) +
                           " must be an object with \"dir_enu\": [e, n, u] (the luminance output's form), got " +
                           c.dump().substr(0, 60));
        const json& d = c.at("dir_enu");
        const Eigen::Vector3d v(d.at(0).get<double>(), d.at(1).get<double>(), d.at(2).get<double>());
        if (!v.allFinite() || std::abs(v.norm() - 1) > 1e-6)
          throw InvalidArgument(at + "cell " + std::to_string(in.cell_dir_enu.size()) + " dir_enu is not a unit vector");
        in.cell_dir_enu.push_back(v);
        in.cell_solid_angle_sr.push_back(c.value("solid_angle_sr", 0.0));
      }
    } else {
      const luminance::Dome dome = luminance::Dome::from_spec(in.frame.dome_spec);
      if (dome.size() != n)
        throw InvalidArgument(at + "dome " + in.frame.dome_spec + " has " + std::to_string(dome.size()) +
                              " cells, S_rgb has " + std::to_string(n));
      for (const auto& c : dome.cells()) {
        in.cell_dir_enu.push_back(c.dir_enu);
        in.cell_solid_angle_sr.push_back(c.solid_angle_sr);
      }
    }
    if (j.contains("sun") && j["sun"].is_object()) in.sun_clipped = j["sun"].value("clipped", false);
    if (j.contains("sh9")) {
      const json& sh = j["sh9"];
      if (!sh.is_array() || sh.size() != 9) throw ParseError(at + "\"sh9\" must be 9 entries of [r, g, b]");
      for (int k = 0; k < 9; ++k) {
        const json& v = sh[static_cast<std::size_t>(k)];
        if (!v.is_array() || v.size() != 3) throw ParseError(at + "\"sh9\" entries must be [r, g, b]");
        in.sh9[static_cast<std::size_t>(k)] = {v[0].get<double>(), v[1].get<double>(), v[2].get<double>()};
        if (!in.sh9[static_cast<std::size_t>(k)].allFinite())
          throw InvalidArgument(at + "sh9[" + std::to_string(k) + "] is not finite");
      }
      in.sh9_from_json = true;
    } else {
      for (std::size_t i = 0; i < n; ++i) {
        const std::array<double, 9> y = sh9_basis(in.cell_dir_enu[i]);
        const Eigen::Vector3d s(in.frame.S_rgb[i][0], in.frame.S_rgb[i][1], in.frame.S_rgb[i][2]);
        for (std::size_t k = 0; k < 9; ++k) in.sh9[k] += y[k] * s;
      }
    }
  } catch (const json::exception& e) {
    throw ParseError(at + e.what());
  }
  return in;
}

SkyInput read_sky_input(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw IoError("cannot open sky file '" + path + "'");
  std::stringstream ss;
  ss << f.rdbuf();
  return parse_sky_input(ss.str(), path);
}

}  // namespace skyshade::runtime
