// The main job on bundled data, until the replay session exists: a day of the sun over the
// Asuka site, mapped to the geodesic dome and into the sky camera through its mrcal model.
#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <numbers>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/site_frame.hpp"
#include "skyshade/calib/sun.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/capture/clock.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "svg.hpp"

namespace skyshade::cli {
namespace {

struct Sample {
  std::string time;
  calib::SunPosition sun;
  int cell = -1;
  Eigen::Vector2d pixel{NAN, NAN};
  calib::PointStatus status = calib::PointStatus::kBehindCamera;
};

calib::CivilTime parse_date(const std::string& date, int utc_offset_min) {
  calib::CivilTime t = calib::parse_iso8601(date + "T00:00:00Z");
  t.utc_offset_min = utc_offset_min;
  return t;
}

// The command line: the site, the day and the sampling.
struct DemoOptions {
  std::string model_path;
  std::string out_dir;
  std::string date;
  double utc_offset_h = 9;
  double step_min = 10;
  calib::SunOptions sun;
};

DemoOptions parse_demo_options(const Args& args) {
  DemoOptions o;
  o.model_path = args.value("model").value_or("fixtures/camera-models/figueroa-splined.cameramodel");
  o.out_dir = args.required("out");
  o.utc_offset_h = args.number_or("utc-offset", 9, Range::between(-18, 18));
  o.step_min = args.number_or("step-min", 10, Range::between(1, 240));
  // Asuka, Nara: the site of the demo (issue: the demo a newcomer runs first).
  o.sun.latitude_deg = args.number_or("lat", 34.4700);
  o.sun.longitude_deg = args.number_or("lon", 135.8100);
  o.sun.height_m = args.number_or("height", 140.0);
  o.date = args.value("date").value_or("2026-06-21");
  return o;
}

// The sun every step_min over the day, its dome cell and its pixel; counts the cells' visits.
std::vector<Sample> sun_samples(const DemoOptions& o, const calib::CivilTime& day, const luminance::Dome& dome,
                                const calib::CameraModel& model, const Eigen::Matrix3d& R_cam_enu,
                                std::vector<int>& cell_visits) {
  std::vector<Sample> samples;
  const double jd0 = calib::julian_day_ut(day);
  const int steps = static_cast<int>(std::floor(24 * 60 / o.step_min));
  for (int k = 0; k <= steps; ++k) {
    Sample s;
    calib::CivilTime t = day;
    const double minutes = k * o.step_min;
    t.hour = static_cast<int>(minutes / 60);
    t.minute = static_cast<int>(std::fmod(minutes, 60));
    if (t.hour == 24) t.minute = 0;
    s.time = calib::format_iso8601(t);
    s.sun = calib::sun_position(jd0 + minutes / 1440.0, o.sun);
    if (s.sun.elevation_deg > 0) {
      s.cell = dome.cell_of(s.sun.dir_enu);
      ++cell_visits[s.cell];
      const Eigen::Vector3d v_cam = R_cam_enu * s.sun.dir_enu;
      double q[2];
      model.project(v_cam.data(), 1, q, &s.status);
      s.pixel = {q[0], q[1]};
    }
    samples.push_back(s);
  }
  return samples;
}

// Which dome cells does this lens see, pointed up?
struct CellView {
  std::vector<double> pixels;  // 2 per cell
  std::vector<calib::PointStatus> status;
  std::size_t cells_seen = 0;
  double sr_seen = 0;
};

CellView cells_in_view(const luminance::Dome& dome, const calib::CameraModel& model, const Eigen::Matrix3d& R_cam_enu) {
  CellView view;
  std::vector<double> cell_dirs_cam(3 * dome.size());
  view.pixels.resize(2 * dome.size());
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const Eigen::Vector3d v = R_cam_enu * dome.cell(i).dir_enu;
    for (int c = 0; c < 3; ++c) cell_dirs_cam[3 * i + c] = v[c];
  }
  view.status.assign(dome.size(), calib::PointStatus::kOk);  // every entry overwritten by project()
  model.project(cell_dirs_cam.data(), dome.size(), view.pixels.data(), view.status.data());
  for (std::size_t i = 0; i < dome.size(); ++i)
    if (view.status[i] == calib::PointStatus::kOk) ++view.cells_seen, view.sr_seen += dome.cell(i).solid_angle_sr;
  return view;
}

// The sky camera's view: image frame, dome cells it sees, the sun's track. Returns its path.
std::string write_sky_camera_svg(const DemoOptions& o, const calib::CameraModel& model, const luminance::Dome& dome,
                                 const CellView& view, const std::vector<int>& cell_visits,
                                 const std::vector<Sample>& samples) {
  const double scale = 720.0 / std::max(model.width_px(), model.height_px());
  Svg svg(model.width_px() * scale, model.height_px() * scale + 40);
  svg.rect(0, 0, model.width_px() * scale, model.height_px() * scale, "fill:#102040");
  for (std::size_t i = 0; i < dome.size(); ++i) {
    if (!calib::has_value(view.status[i])) continue;
    const char* style = view.status[i] == calib::PointStatus::kOk
                            ? (cell_visits[i] ? "fill:#ffd040" : "fill:#a0c0ff")
                            : "fill:#606060";
    svg.circle(view.pixels[2 * i] * scale, view.pixels[2 * i + 1] * scale, 2.5, style);
  }
  std::vector<std::pair<double, double>> track;
  for (const auto& s : samples) {
    if (calib::has_value(s.status)) {
      track.emplace_back(s.pixel.x() * scale, s.pixel.y() * scale);
      if (s.time.substr(14, 5) == "00:00")
        svg.text(s.pixel.x() * scale + 6, s.pixel.y() * scale - 4, s.time.substr(11, 2) + "h",
                 "font-size:11px;fill:white");
    }
  }
  svg.polyline(track, "stroke:#ff6020;stroke-width:2");
  char caption[256];
  std::snprintf(caption, sizeof caption, "%s, looking up (image right = east, down = north)",
                std::filesystem::path(o.model_path).filename().c_str());
  svg.text(6, model.height_px() * scale + 16, caption, "font-size:12px");
  std::snprintf(caption, sizeof caption,
                "sun %s (UTC%+.1f) at %.4f N %.4f E; %zu of %zu %s cells in view (gold: crossed)",
                o.date.c_str(), o.utc_offset_h, o.sun.latitude_deg,
                o.sun.longitude_deg, view.cells_seen, dome.size(), dome.spec().c_str());
  svg.text(6, model.height_px() * scale + 34, caption, "font-size:12px");
  const std::string svg_path = o.out_dir + "/sky_camera.svg";
  svg.save(svg_path);
  return svg_path;
}

// The day's track in numbers.
struct TrackSummary {
  int daylight = 0;  // samples with the sun above the horizon
  int visible = 0;   // samples with the sun in the lens's valid view
  double max_elevation_deg = -90;
  std::string max_elevation_time;
  int cells_visited = 0;  // distinct dome cells the sun crosses
};

TrackSummary summarize_track(const std::vector<Sample>& samples, const std::vector<int>& cell_visits) {
  TrackSummary t;
  for (const auto& s : samples) {
    if (s.sun.elevation_deg > 0) ++t.daylight;
    if (s.status == calib::PointStatus::kOk) ++t.visible;
    if (s.sun.elevation_deg > t.max_elevation_deg) t.max_elevation_deg = s.sun.elevation_deg, t.max_elevation_time = s.time;
  }
  for (int v : cell_visits) t.cells_visited += v > 0;
  return t;
}

// sun_track.json's content: the site, the view, the track and its summary.
nlohmann::ordered_json sun_track_json(const DemoOptions& o, const calib::CameraModel& model,
                                      const luminance::Dome& dome, const CellView& view,
                                      const std::vector<Sample>& samples, const TrackSummary& summary,
                                      double elapsed_s) {
  nlohmann::ordered_json j;
  j["site"] = {{"latitude_deg", o.sun.latitude_deg},
               {"longitude_deg", o.sun.longitude_deg},
               {"height_m", o.sun.height_m}};
  j["model"] = o.model_path;
  j["lensmodel"] = model.lensmodel_name();
  j["dome"] = dome.spec();
  j["n_cells"] = dome.size();
  j["cells_in_view"] = view.cells_seen;
  j["solid_angle_in_view_sr"] = view.sr_seen;
  nlohmann::ordered_json track_json = nlohmann::ordered_json::array();
  for (const auto& s : samples) {
    nlohmann::ordered_json sj;
    sj["time"] = s.time;
    sj["azimuth_deg"] = s.sun.azimuth_deg;
    sj["elevation_deg"] = s.sun.elevation_deg;
    sj["dir_enu"] = {s.sun.dir_enu.x(), s.sun.dir_enu.y(), s.sun.dir_enu.z()};
    sj["dome_cell"] = s.cell;
    if (calib::has_value(s.status)) sj["pixel"] = {s.pixel.x(), s.pixel.y()};
    else sj["pixel"] = nullptr;
    sj["pixel_status"] = calib::to_string(s.status);
    track_json.push_back(sj);
  }
  j["samples_daylight"] = summary.daylight;
  j["samples_in_view"] = summary.visible;
  j["max_elevation_deg"] = summary.max_elevation_deg;
  j["max_elevation_time"] = summary.max_elevation_time;
  j["dome_cells_visited"] = summary.cells_visited;
  j["wall_s"] = elapsed_s;
  j["sun_track"] = track_json;
  return j;
}

void print_demo_summary(const DemoOptions& o, const calib::CameraModel& model, const luminance::Dome& dome,
                        const CellView& view, const TrackSummary& t, std::size_t n_samples,
                        const std::string& json_path, const std::string& svg_path) {
  std::printf("site              %.4f N %.4f E, %.1f m (WGS84)\n", o.sun.latitude_deg,
              o.sun.longitude_deg, o.sun.height_m);
  std::printf("sky camera        %s (%s)\n", o.model_path.c_str(), model.lensmodel_name().c_str());
  std::printf("dome              %s: %zu cells, %zu in the lens's valid view (%.3f of 2 pi sr)\n",
              dome.spec().c_str(), dome.size(), view.cells_seen, view.sr_seen / (2 * std::numbers::pi));
  std::printf("sun               %d of %zu samples in daylight, %d in view; highest %.2f deg at %s\n",
              t.daylight, n_samples, t.visible, t.max_elevation_deg, t.max_elevation_time.c_str());
  std::printf("dome cells        the sun crosses %d cells\n", t.cells_visited);
  std::printf("wrote             %s, %s\n", json_path.c_str(), svg_path.c_str());
}

}  // namespace

int run_demo(const Argv& argv) {
  const Args args(argv, {"model", "date", "lat", "lon", "height", "utc-offset", "dome", "step-min", "out"},
                  {"json"});
  args.allow_positionals(0);
  const DemoOptions o = parse_demo_options(args);
  const calib::CivilTime day = parse_date(o.date, static_cast<int>(std::lround(o.utc_offset_h * 60)));
  const luminance::Dome dome = luminance::Dome::from_spec(args.value("dome").value_or("geodesic:8"));
  const calib::CameraModel model = calib::CameraModel::load(o.model_path);
  const calib::SiteFrame site({o.sun.latitude_deg, o.sun.longitude_deg, o.sun.height_m});
  capture::Stopwatch watch;

  // Sky camera looking straight up: camera x = east, y = north, z = up (x right, y down in
  // the image), so R_enu_cam has those columns and R_cam_enu is its transpose.
  Eigen::Matrix3d R_enu_cam;
  R_enu_cam.col(0) = Eigen::Vector3d::UnitX();
  R_enu_cam.col(1) = Eigen::Vector3d::UnitY();
  R_enu_cam.col(2) = Eigen::Vector3d::UnitZ();
  const Eigen::Matrix3d R_cam_enu = R_enu_cam.transpose();

  std::vector<int> cell_visits(dome.size(), 0);
  const std::vector<Sample> samples = sun_samples(o, day, dome, model, R_cam_enu, cell_visits);
  const CellView view = cells_in_view(dome, model, R_cam_enu);
  const double elapsed_s = watch.elapsed_s();

  std::filesystem::create_directories(o.out_dir);
  const std::string svg_path = write_sky_camera_svg(o, model, dome, view, cell_visits, samples);
  const TrackSummary summary = summarize_track(samples, cell_visits);
  const nlohmann::ordered_json j = sun_track_json(o, model, dome, view, samples, summary, elapsed_s);
  const std::string json_path = o.out_dir + "/sun_track.json";
  write_file_replacing(json_path, json_text(j, 1) + "\n", "sun track");

  std::fprintf(stderr, "demo: %zu samples in %.1f ms\n", samples.size(), elapsed_s * 1e3);
  print_demo_summary(o, model, dome, view, summary, samples.size(), json_path, svg_path);
  if (args.flag("json")) {
    nlohmann::ordered_json short_json = j;
    short_json.erase("sun_track");
    std::cout << json_text(short_json) << "\n";
  }
  return 0;
}

}  // namespace skyshade::cli
