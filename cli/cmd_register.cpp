// skyshade register: the site's registration (docs/REGISTRATION.md). The model placement from
// the site file's control points, the sky camera's orientation from a sun track, the HMD pose
// from one frame's tag detections; written to REGISTRATION.json with statuses, residuals and
// covariances.
#include <algorithm>
#include <cmath>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

#include "args.hpp"
#include "skyshade/base/write_file.hpp"
#include "skyshade/base/read_file.hpp"
#include "cli_io.hpp"
#include "skyshade/base/parse_number.hpp"
#include "commands.hpp"
#include "skyshade/session/recorded_frames.hpp"
#include "skyshade/session/sun_track.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/capture/replay.hpp"
#include "svg.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/sun_track.hpp"
#include "skyshade/calib/detect.hpp"
#include "skyshade/runtime/hmd_view.hpp"
#include "skyshade/calib/registration.hpp"
#include "skyshade/calib/site_file.hpp"
#include "skyshade/calib/time.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {
namespace {

using nlohmann::ordered_json;

ordered_json matrix_json(const Eigen::MatrixXd& m) {
  ordered_json rows = ordered_json::array();
  for (Eigen::Index r = 0; r < m.rows(); ++r) {
    ordered_json row = ordered_json::array();
    for (Eigen::Index c = 0; c < m.cols(); ++c) row.push_back(m(r, c));
    rows.push_back(row);
  }
  return rows;
}
ordered_json vec_json(const Eigen::VectorXd& v) {
  ordered_json a = ordered_json::array();
  for (Eigen::Index i = 0; i < v.size(); ++i) a.push_back(v[i]);
  return a;
}
// NaN is not JSON: null.
ordered_json num(double v) { return std::isfinite(v) ? ordered_json(v) : ordered_json(nullptr); }

// TAGS.json: {"detections": [{"id": N, "corners": [[x, y] x 4]}, ...]} (skyshade detect --json),
// pixels in the project's convention.
std::vector<calib::TagObservation> read_tags(const std::string& path) {
  const std::string text = read_regular_file(path, 64u << 20, "tag detections");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw ParseError(path + ": not valid JSON: " + e.what());
  }
  if (!j.is_object() || !j.contains("detections") || !j["detections"].is_array())
    throw ParseError(path + ": expected {\"detections\": [...]}");
  std::vector<calib::TagObservation> out;
  for (std::size_t i = 0; i < j["detections"].size(); ++i) {
    const auto& d = j["detections"][i];
    const std::string where = path + ": detections[" + std::to_string(i) + "]";
    if (!d.is_object() || !d.contains("id") || !d["id"].is_number_integer() || !d.contains("corners") ||
        !d["corners"].is_array() || d["corners"].size() != 4)
      throw ParseError(where + ": expected {\"id\": integer, \"corners\": [[x, y] x 4]}");
    calib::TagObservation o;
    o.tag_id = base::json_integer<int>(d["id"], where + ".id", 0, 1 << 20);
    for (std::size_t k = 0; k < 4; ++k) {
      const auto& c = d["corners"][k];
      if (!c.is_array() || c.size() != 2 || !c[0].is_number() || !c[1].is_number())
        throw ParseError(where + ".corners[" + std::to_string(k) + "]: expected [x, y]");
      o.corners_px[k] = {c[0].get<double>(), c[1].get<double>()};
    }
    out.push_back(o);
  }
  return out;
}

ordered_json placement_json(const calib::PlacementResult& r) {
  ordered_json j;
  j["status"] = std::string(calib::to_string(r.status));
  j["message"] = r.message;
  j["source"] = "control_points";
  if (r.ok()) {
    j["T_enu_model"] = matrix_json(r.T_enu_model.matrix());
    j["scale"] = r.scale;
    j["scale_sigma"] = r.scale_sigma;
    j["covariance_w_rad_t_m"] = matrix_json(r.covariance);
    j["rotation_sigma_deg"] = vec_json(r.rotation_sigma_deg);
    j["translation_sigma_m"] = vec_json(r.translation_sigma_m);
    j["rms_m"] = num(r.rms_m);
    j["chi2_per_dof"] = num(r.chi2_per_dof);
  }
  ordered_json pts = ordered_json::array();
  for (const auto& p : r.points) {
    ordered_json e;
    e["name"] = p.name;
    e["status"] = std::string(calib::to_string(p.status));
    e["residual_enu_m"] = p.residual_enu_m.allFinite() ? vec_json(p.residual_enu_m) : ordered_json(nullptr);
    e["residual_sigma"] = num(p.residual_sigma);
    pts.push_back(e);
  }
  j["points"] = pts;
  return j;
}

ordered_json sky_json(const calib::SkyOrientationResult& r) {
  ordered_json j;
  j["status"] = std::string(calib::to_string(r.status));
  j["message"] = r.message;
  j["track_span_deg"] = r.track_span_deg;
  j["duration_s"] = r.duration_s;
  j["used"] = r.used;
  if (r.ok() || r.status == calib::RegistrationStatus::kPoorlyConstrained) {
    j["R_enu_skycam"] = matrix_json(r.R_enu_skycam);
    j["heading_deg"] = num(r.heading_deg);
    j["heading_sigma_deg"] = num(r.heading_sigma_deg);
    j["tilt_deg"] = num(r.tilt_deg);
    j["tilt_sigma_deg"] = num(r.tilt_sigma_deg);
    j["rotation_sigma_deg_enu"] = vec_json(r.rotation_sigma_deg);
    j["covariance_w_rad2"] = matrix_json(r.covariance);
    j["rms_deg"] = num(r.rms_deg);
    j["chi2_per_dof"] = num(r.chi2_per_dof);
  }
  ordered_json s = ordered_json::array();
  for (const auto& x : r.sightings) {
    ordered_json e;
    e["status"] = std::string(calib::to_string(x.status));
    e["sun_azimuth_deg"] = num(x.azimuth_deg);
    e["sun_elevation_deg"] = num(x.elevation_deg);
    e["residual_deg"] = num(x.residual_deg);
    s.push_back(e);
  }
  j["sightings"] = s;
  return j;
}

ordered_json hmd_json(const calib::HmdPoseResult& r) {
  ordered_json j;
  j["status"] = std::string(calib::to_string(r.status));
  j["message"] = r.message;
  j["used"] = r.used;
  if (r.ok() || r.status == calib::RegistrationStatus::kPoorlyConstrained) {
    j["T_enu_hmd"] = matrix_json(r.T_enu_hmd.matrix());
    j["rms_px"] = num(r.rms_px);
    j["rotation_sigma_deg_enu"] = vec_json(r.rotation_sigma_deg);
    j["position_sigma_m"] = vec_json(r.position_sigma_m);
    j["covariance_w_rad_c_m"] = matrix_json(r.covariance);
  }
  ordered_json c = ordered_json::array();
  for (const auto& x : r.corners) {
    ordered_json e;
    e["tag_id"] = x.tag_id;
    e["corner"] = x.corner;
    e["status"] = std::string(calib::to_string(x.status));
    e["residual_px"] = x.residual_px.allFinite() ? vec_json(x.residual_px) : ordered_json(nullptr);
    c.push_back(e);
  }
  j["corners"] = c;
  return j;
}

// Residual plots: the sun sightings' angular residuals over time (top), the HMD corners' pixel
// residuals (bottom); outliers red, other refused items grey.
void write_svg(const std::string& path, const calib::SkyOrientationResult* sky,
               const std::vector<calib::SunSighting>* track, const calib::HmdPoseResult* hmd) {
  const double W = 720, H = 520, x0 = 60, x1 = W - 20;
  Svg svg(W, H);
  svg.rect(0, 0, W, H, "fill:white");
  auto panel = [&](double top, double height, const std::string& title, const std::vector<double>& x,
                   const std::vector<double>& y, const std::vector<calib::ItemStatus>& st, const std::string& unit) {
    svg.rect(x0, top, x1 - x0, height, "fill:none;stroke:#888");
    svg.text(x0, top - 6, title, "font-size:13px");
    if (x.empty()) return;
    double xmin = x.front(), xmax = x.front(), ymax = 0;
    for (std::size_t i = 0; i < x.size(); ++i) {
      xmin = std::min(xmin, x[i]), xmax = std::max(xmax, x[i]);
      if (std::isfinite(y[i]) && st[i] == calib::ItemStatus::kUsed) ymax = std::max(ymax, y[i]);
    }
    if (!(ymax > 0)) ymax = 1;
    ymax *= 1.1;
    if (xmax <= xmin) xmax = xmin + 1;
    for (std::size_t i = 0; i < x.size(); ++i) {
      if (!std::isfinite(y[i])) continue;
      const double px = x0 + (x[i] - xmin) / (xmax - xmin) * (x1 - x0);
      const double py = top + height - std::min(y[i], ymax) / ymax * height;
      const char* colour = st[i] == calib::ItemStatus::kUsed ? "#1f77b4" : st[i] == calib::ItemStatus::kOutlier ? "#d62728" : "#999";
      svg.circle(px, py, 2.5, std::string("fill:") + colour);
    }
    std::ostringstream label;
    label.precision(3);
    label << ymax << " " << unit;
    svg.text(4, top + 12, label.str(), "font-size:11px");
    svg.text(4, top + height, "0", "font-size:11px");
  };
  if (sky && track) {
    std::vector<double> x, y;
    std::vector<calib::ItemStatus> st;
    for (std::size_t i = 0; i < track->size(); ++i) {
      x.push_back(static_cast<double>((*track)[i].wall_ns - track->front().wall_ns) * 1e-9 / 60);
      y.push_back(sky->sightings[i].residual_deg);
      st.push_back(sky->sightings[i].status);
    }
    panel(30, 200, "sun sightings: angular residual (deg) vs minutes (blue used, red outlier)", x, y, st, "deg");
  }
  if (hmd) {
    std::vector<double> x, y;
    std::vector<calib::ItemStatus> st;
    for (std::size_t i = 0; i < hmd->corners.size(); ++i) {
      x.push_back(static_cast<double>(i));
      y.push_back(hmd->corners[i].residual_px.norm());
      st.push_back(hmd->corners[i].status);
    }
    panel(290, 200, "HMD tag corners: reprojection residual (px) per corner (blue used, red outlier)", x, y, st, "px");
  }
  svg.save(path);
}

// One bracket of the sun's track as a line of the registration's report.
ordered_json sun_track_line(const session::SunTrackBracket& b) {
  ordered_json line;
  line["bracket_id"] = b.bracket_id;
  line["wall_ns"] = b.wall_ns;
  if (b.centroid_px) line["centroid_px"] = {b.centroid_px->x(), b.centroid_px->y()};
  if (b.dir_cam) line["dir_cam"] = {b.dir_cam->x(), b.dir_cam->y(), b.dir_cam->z()};
  line["sun"] = b.sun;
  if (!b.note.empty()) line["note"] = b.note;
  return line;
}

// What the steps found: the report as it grows, the refusals, and what the plot needs.
struct Registration {
  ordered_json report;
  std::vector<std::string> refused;
  std::optional<calib::SkyOrientationResult> sky_result;
  std::optional<calib::HmdPoseResult> hmd_result;
  std::vector<calib::SunSighting> track;
};

// Model placement: from the site file's control points, or as the site file gives it.
void register_placement(const calib::SiteFile& site, Registration& reg) {
  ordered_json& report = reg.report;
  if (site.model_placement.from_control_points) {
    calib::PlacementOptions po;
    po.estimate_scale = site.model_placement.estimate_scale;
    const auto anchors = calib::placement_correspondences(site);
    if (anchors.empty()) {
      report["model_placement"] = {{"status", "not_requested"},
                                   {"message", "the site file has no model anchors; placement not solved"}};
    } else {
      const calib::PlacementResult r = calib::estimate_model_placement(anchors, po);
      report["model_placement"] = placement_json(r);
      if (!r.ok()) reg.refused.push_back("model placement: " + r.message);
      std::cerr << "model placement: " << calib::to_string(r.status) << ": " << r.message << "\n";
    }
  } else {
    report["model_placement"] = {{"status", "ok"},
                                 {"source", "site_file"},
                                 {"T_enu_model", matrix_json(site.model_placement.T_enu_model.matrix())}};
  }
}

// Sky camera orientation from the sun's track: a --sun-track file or the sun found in a
// --recording's brackets.
// The sightings the fit did not use, counted by reason on stderr (each is in the report's
// sightings too): a track whose rows are quietly left out reads as a shorter, weaker track.
void warn_unused_sightings(const calib::SkyOrientationResult& r) {
  std::map<std::string, std::vector<std::size_t>> unused;
  for (std::size_t i = 0; i < r.sightings.size(); ++i)
    if (r.sightings[i].status != calib::ItemStatus::kUsed)
      unused[std::string(calib::to_string(r.sightings[i].status))].push_back(i);
  if (unused.empty()) return;
  std::size_t n = 0;
  std::string what;
  for (const auto& [status, rows] : unused) {
    n += rows.size();
    what += (what.empty() ? "" : ", ") + std::to_string(rows.size()) + " " + status + " (first: sighting " +
            std::to_string(rows.front()) + ")";
  }
  std::cerr << "sky camera: " << n << " of " << r.sightings.size() << " sightings not used: " << what << "\n";
}

void register_sky_camera(const Args& args, const calib::SiteFile& site, const std::string& site_path,
                         Registration& reg) {
  if (args.value("sun-track") && args.value("recording"))
    throw UsageError("give the sun's track once: --sun-track FILE or --recording DIR");
  if (!(args.value("sun-track") || args.value("recording"))) return;
  std::optional<calib::CameraModel> sky_model;
  if (!site.sky_camera_model.empty()) sky_model = calib::CameraModel::load(site.sky_camera_model);
  std::string track_source;
  ordered_json brackets = ordered_json::array();
  if (const auto track_path = args.value("sun-track")) {
    reg.track = calib::read_sun_track(*track_path, sky_model ? &*sky_model : nullptr);
    track_source = *track_path;
  } else {
    const std::string dir = *args.value("recording");
    if (!sky_model) throw InvalidArgument(site_path + ": cameras.sky is needed to find the sun in a recording");
    const double sigma = args.number_or("sun-sigma-deg", 0.03, Range::positive());
    std::cerr << "sky camera: finding the sun in the brackets of " << dir << " ...\n";
    const session::SunTrack track =
        session::sun_track_from_recording(dir, *sky_model, args.value("radiometry").value_or(dir + "/radiometry.json"), sigma);
    reg.track = track.sightings;
    for (const session::SunTrackBracket& b : track.brackets) brackets.push_back(sun_track_line(b));
    track_source = dir;
  }
  calib::SkyOrientationOptions so = calib::sky_orientation_options(site);
  so.max_heading_sigma_deg = args.number_or("max-heading-sigma-deg", so.max_heading_sigma_deg, Range::positive());
  so.min_track_span_deg = args.number_or("min-track-span-deg", so.min_track_span_deg, Range::between(0, 180));
  if (args.value("delta-t")) so.sun.delta_t_s = args.number("delta-t");
  const calib::SkyOrientationResult r = calib::estimate_sky_orientation(reg.track, so);
  reg.report["sky_camera"] = sky_json(r);
  reg.report["sky_camera"]["sun_track"] = track_source;
  if (!brackets.empty()) reg.report["sky_camera"]["brackets"] = brackets;
  reg.sky_result = r;
  warn_unused_sightings(r);
  if (!r.ok()) reg.refused.push_back("sky camera: " + r.message);
  std::cerr << "sky camera: " << calib::to_string(r.status) << ": " << r.message << "\n";
}

// One HMD frame's pose from the surveyed tags in view, as its line of hmd_poses. `seed` is the
// previous frame's pose (reset when this one is not posed); `ok` counts posed frames.
ordered_json hmd_pose_line(const capture::Frame& f, const calib::SiteFile& site, const calib::CameraModel& hmd,
                           const std::vector<calib::SurveyedCorner>& survey, const calib::HmdPoseOptions& po,
                           std::optional<Eigen::Isometry3d>& seed, std::size_t& ok) {
  ordered_json line;
  line["sequence"] = f.sequence;
  line["wall_ns"] = f.t.wall_ns;
  try {
    if (f.status != capture::FrameStatus::Good) throw InvalidArgument(std::string("frame ") + capture::to_string(f.status));
    const runtime::RgbImage rgb = session::rgb_of(f, hmd.width_px(), hmd.height_px());
    const calib::GrayImage g = runtime::to_gray(rgb);
    std::vector<calib::TagObservation> tags;
    for (const calib::TagDetection& d : calib::detect_tags(g, "tag36h11"))
      if (site.tag_corner(d.id, 0)) tags.push_back({d.id, d.corners_px});
    const calib::HmdPoseResult r = calib::estimate_hmd_pose(hmd, tags, survey, po, seed);
    line["status"] = std::string(calib::to_string(r.status));
    line["message"] = r.message;
    line["tags"] = tags.size();
    if (r.ok()) {
      ++ok;
      seed = r.T_enu_hmd;
      line["T_enu_hmd"] = matrix_json(r.T_enu_hmd.matrix());
      line["rms_px"] = r.rms_px;
      line["position_sigma_m"] = {r.position_sigma_m.x(), r.position_sigma_m.y(), r.position_sigma_m.z()};
      line["rotation_sigma_deg"] = {r.rotation_sigma_deg.x(), r.rotation_sigma_deg.y(), r.rotation_sigma_deg.z()};
    } else {
      seed.reset();
    }
  } catch (const Error& e) {
    line["status"] = "refused";
    line["message"] = e.what();
    seed.reset();
  }
  return line;
}

// The HMD's pose in every frame of the recording's HMD camera (role=hmd), from the tags in view.
void register_hmd_poses(const Args& args, const calib::SiteFile& site, Registration& reg) {
  const auto dir = args.value("recording");
  if (!dir || site.hmd_camera_model.empty()) return;
  const capture::RecordingIndex index = capture::read_recording_index(*dir);
  std::string cam;
  for (const auto& c : index.cameras)
    if (const auto r = c.settings.find("role"); r != c.settings.end() && r->second == "hmd") cam = c.dir;
  if (cam.empty()) return;
  const calib::CameraModel hmd = calib::CameraModel::load(site.hmd_camera_model);
  const std::vector<calib::SurveyedCorner> survey = calib::surveyed_corners(site);
  calib::HmdPoseOptions po;
  po.corner_sigma_px = args.number_or("corner-sigma-px", po.corner_sigma_px, Range::positive());
  capture::ReplayOptions ro;
  ro.camera = cam;
  capture::ReplaySource source(*dir, ro);
  ordered_json poses = ordered_json::array();
  std::optional<Eigen::Isometry3d> seed;
  std::size_t ok = 0, n = 0;
  source.start();
  while (true) {
    std::optional<capture::Frame> f;
    try {
      f = source.next(std::chrono::seconds(1));
    } catch (const capture::EndOfStream&) {
      break;
    }
    if (!f) continue;
    ++n;
    poses.push_back(hmd_pose_line(*f, site, hmd, survey, po, seed, ok));
    std::fprintf(stderr, "\rhmd: frame %zu, %zu posed", n, ok);
  }
  source.stop();
  std::fprintf(stderr, "\n");
  reg.report["hmd_poses"] = {{"camera", cam}, {"frames", n}, {"posed", ok}, {"poses", poses}};
  std::cerr << "hmd: " << ok << " of " << n << " frames posed from the surveyed tags\n";
}

// HMD pose from one frame's detections (--tags).
void register_hmd_from_tags(const Args& args, const calib::SiteFile& site, const std::string& site_path,
                            Registration& reg) {
  const auto tags_path = args.value("tags");
  if (!tags_path) return;
  if (site.hmd_camera_model.empty())
    throw InvalidArgument(site_path + ": cameras.hmd is needed to register the HMD from tags");
  const calib::CameraModel hmd = calib::CameraModel::load(site.hmd_camera_model);
  calib::HmdPoseOptions ho;
  ho.corner_sigma_px = args.number_or("corner-sigma-px", ho.corner_sigma_px, Range::positive());
  const calib::HmdPoseResult r = calib::estimate_hmd_pose(hmd, read_tags(*tags_path), calib::surveyed_corners(site), ho);
  reg.report["hmd"] = hmd_json(r);
  reg.report["hmd"]["tags"] = *tags_path;
  reg.hmd_result = r;
  if (!r.ok()) reg.refused.push_back("hmd: " + r.message);
  std::cerr << "hmd: " << calib::to_string(r.status) << ": " << r.message << "\n";
}

void write_report(const std::string& out_path, const ordered_json& report) {
  write_file_replacing(out_path, json_text(report, 2) + "\n", "registration report");
}

}  // namespace

int run_register(const Argv& argv) {
  const Args args(argv,
                  {"site", "sun-track", "tags", "out", "corner-sigma-px", "max-heading-sigma-deg",
                   "min-track-span-deg", "delta-t", "svg", "recording", "radiometry", "sun-sigma-deg"},
                  {"json"});
  args.allow_positionals(0);
  const std::string site_path = args.required("site");
  const std::string out_path = args.required("out");
  const calib::SiteFile site = calib::load_site_file(site_path);

  Registration reg;
  ordered_json& report = reg.report;
  report["format"] = "skyshade-registration";
  report["version"] = 1;
  report["site"] = site_path;
  report["origin"] = {{"latitude_deg", site.origin.latitude_deg},
                      {"longitude_deg", site.origin.longitude_deg},
                      {"height_m", site.origin.height_m},
                      {"height_datum", "ellipsoidal"}};
  register_placement(site, reg);
  register_sky_camera(args, site, site_path, reg);
  register_hmd_poses(args, site, reg);
  register_hmd_from_tags(args, site, site_path, reg);

  if (const auto svg_path = args.value("svg")) {
    write_svg(*svg_path, reg.sky_result ? &*reg.sky_result : nullptr, &reg.track,
              reg.hmd_result ? &*reg.hmd_result : nullptr);
    report["svg"] = *svg_path;
  }
  report["ok"] = reg.refused.empty();
  write_report(out_path, report);
  if (args.flag("json")) std::cout << json_text(report) << "\n";
  if (!reg.refused.empty()) {
    std::string all;
    for (const auto& r : reg.refused) all += (all.empty() ? "" : "; ") + r;
    throw InvalidArgument("registration refused (" + out_path + " written with the details): " + all);
  }
  return 0;
}

}  // namespace skyshade::cli
