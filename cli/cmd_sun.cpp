#include <cmath>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"

namespace skyshade::cli {

int run_sun(const Argv& argv) {
  const Args args(argv,
                  {"lat", "lon", "height", "time", "delta-t", "pressure", "temperature",
                   "refraction", "slope", "azimuth-rotation"},
                  {"json"});
  if (!args.positionals().empty()) throw UsageError("unexpected argument '" + args.positionals()[0] + "'");
  calib::SunOptions o;
  o.latitude_deg = args.number("lat");
  o.longitude_deg = args.number("lon");
  o.height_m = args.number("height");
  o.pressure_mbar = args.number_or("pressure", o.pressure_mbar);
  o.temperature_c = args.number_or("temperature", o.temperature_c);
  o.delta_t_s = args.number_or("delta-t", o.delta_t_s);
  o.refraction_at_horizon_deg = args.number_or("refraction", o.refraction_at_horizon_deg);
  o.surface_slope_deg = args.number_or("slope", o.surface_slope_deg);
  o.surface_azimuth_rotation_deg = args.number_or("azimuth-rotation", o.surface_azimuth_rotation_deg);
  const bool delta_t_estimated = std::isnan(o.delta_t_s);
  const calib::CivilTime time = calib::parse_iso8601(args.required("time"));
  const double jd = calib::julian_day_ut(time);
  const calib::SunPosition s = calib::sun_position(jd, o);

  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["time"] = calib::format_iso8601(time);
    j["julian_day"] = s.julian_day;
    j["delta_t_s"] = s.delta_t_s;
    j["delta_t_estimated"] = delta_t_estimated;
    j["latitude_deg"] = o.latitude_deg;
    j["longitude_deg"] = o.longitude_deg;
    j["height_m"] = o.height_m;
    j["zenith_deg"] = s.zenith_deg;
    j["azimuth_deg"] = s.azimuth_deg;
    j["elevation_deg"] = s.elevation_deg;
    j["zenith_true_deg"] = s.zenith_true_deg;
    j["elevation_true_deg"] = 90.0 - s.zenith_true_deg;
    j["refraction_applied"] = s.refraction_applied;
    j["incidence_deg"] = s.incidence_deg;
    j["dir_enu"] = {s.dir_enu.x(), s.dir_enu.y(), s.dir_enu.z()};
    j["dir_enu_true"] = {s.dir_enu_true.x(), s.dir_enu_true.y(), s.dir_enu_true.z()};
    j["heliocentric_longitude_deg"] = s.heliocentric_longitude_deg;
    j["heliocentric_latitude_deg"] = s.heliocentric_latitude_deg;
    j["earth_sun_distance_au"] = s.earth_sun_distance_au;
    j["nutation_longitude_deg"] = s.nutation_longitude_deg;
    j["nutation_obliquity_deg"] = s.nutation_obliquity_deg;
    j["true_obliquity_deg"] = s.true_obliquity_deg;
    j["right_ascension_deg"] = s.right_ascension_deg;
    j["declination_deg"] = s.declination_deg;
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("time              %s  (JD %.6f UT)\n", calib::format_iso8601(time).c_str(), s.julian_day);
  std::printf("delta-T           %.3f s%s\n", s.delta_t_s, delta_t_estimated ? " (estimated)" : "");
  std::printf("zenith            %.6f deg  (refraction %s)\n", s.zenith_deg,
              s.refraction_applied ? "applied" : "off: sun below the horizon");
  std::printf("azimuth           %.6f deg  (from north, clockwise)\n", s.azimuth_deg);
  std::printf("elevation         %.6f deg\n", s.elevation_deg);
  std::printf("zenith (true)     %.6f deg  (no refraction)\n", s.zenith_true_deg);
  std::printf("incidence         %.6f deg  (slope %g, azimuth rotation %g)\n", s.incidence_deg,
              o.surface_slope_deg, o.surface_azimuth_rotation_deg);
  std::printf("dir_enu           %.9f %.9f %.9f\n", s.dir_enu.x(), s.dir_enu.y(), s.dir_enu.z());
  std::printf("dir_enu (true)    %.9f %.9f %.9f\n", s.dir_enu_true.x(), s.dir_enu_true.y(),
              s.dir_enu_true.z());
  return 0;
}

}  // namespace skyshade::cli
