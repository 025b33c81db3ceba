#include "skyshade/base/write_file.hpp"
#include "skyshade/calib/calib_report.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>

#include <nlohmann/json.hpp>

#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

std::string fmt(double v, int precision = 3) {
  if (!std::isfinite(v)) return "n/a";
  std::ostringstream s;
  s.precision(precision);
  s << v;
  return s.str();
}

void write_text(const std::string& path, const std::string& text) { write_file_replacing(path, text, "report"); }

// A colour ramp (dark blue -> green -> yellow -> red) for t in [0, 1].
std::string ramp(double t) {
  t = std::clamp(std::isfinite(t) ? t : 1.0, 0.0, 1.0);
  const double r = std::clamp(1.5 * t - 0.2, 0.0, 1.0);
  const double g = std::clamp(t < 0.7 ? 0.2 + t : 1.9 - 1.6 * t, 0.0, 1.0);
  const double b = std::clamp(0.8 - 1.2 * t, 0.0, 1.0);
  char buf[16];
  std::snprintf(buf, sizeof buf, "#%02x%02x%02x", static_cast<int>(r * 255), static_cast<int>(g * 255),
                static_cast<int>(b * 255));
  return buf;
}

struct Canvas {
  double W, H, scale;  // image size, px -> svg units
  std::ostringstream s;
  Canvas(double w, double h, const std::string& title) : W(w), H(h), scale(900.0 / std::max(w, h)) {
    s << "<svg xmlns='http://www.w3.org/2000/svg' width='" << W * scale + 20 << "' height='"
      << H * scale + 50 << "' font-family='sans-serif' font-size='12'>\n"
      << "<text x='10' y='16'>" << title << "</text>\n"
      << "<rect x='10' y='30' width='" << W * scale << "' height='" << H * scale
      << "' fill='#f4f4f4' stroke='#444'/>\n";
  }
  double X(double u) const { return 10 + (u + 0.5) * scale; }
  double Y(double v) const { return 30 + (v + 0.5) * scale; }
  std::string done() {
    s << "</svg>\n";
    return s.str();
  }
};

std::string residual_vectors_svg(const CalibrationResult& r) {
  const double W = r.options.imager_width_px, H = r.options.imager_height_px;
  // Arrow length: the RMS residual drawn as 2 % of the image width.
  const double gain = r.rms_px > 0 ? 0.02 * W / (r.rms_px * std::sqrt(2.0)) : 1.0;
  Canvas c(W, H, "Residual vectors (projected - observed), x" + fmt(gain, 3) + "; red: outliers");
  const std::size_t step = std::max<std::size_t>(1, r.residuals.size() / 6000);
  for (std::size_t k = 0; k < r.residuals.size(); k += step) {
    const auto& p = r.residuals[k];
    const double x0 = c.X(p.x_px), y0 = c.Y(p.y_px);
    if (p.outlier) {
      c.s << "<circle cx='" << x0 << "' cy='" << y0 << "' r='2' fill='red'/>\n";
      continue;
    }
    c.s << "<line x1='" << x0 << "' y1='" << y0 << "' x2='" << c.X(p.x_px + gain * p.dx_px) << "' y2='"
        << c.Y(p.y_px + gain * p.dy_px) << "' stroke='#1f4e9c' stroke-width='0.8'/>\n";
  }
  return c.done();
}

std::string residual_magnitudes_svg(const CalibrationResult& r) {
  const double W = r.options.imager_width_px, H = r.options.imager_height_px;
  const double top = std::max(1e-9, 3 * r.rms_px * std::sqrt(2.0));
  Canvas c(W, H, "Residual magnitude (0 .. " + fmt(top) + " px, blue to red); red rings: outliers");
  const std::size_t step = std::max<std::size_t>(1, r.residuals.size() / 8000);
  for (std::size_t k = 0; k < r.residuals.size(); k += step) {
    const auto& p = r.residuals[k];
    const double e = std::hypot(p.dx_px, p.dy_px);
    if (p.outlier)
      c.s << "<circle cx='" << c.X(p.x_px) << "' cy='" << c.Y(p.y_px) << "' r='3' fill='none' stroke='red'/>\n";
    else
      c.s << "<circle cx='" << c.X(p.x_px) << "' cy='" << c.Y(p.y_px) << "' r='1.6' fill='" << ramp(e / top) << "'/>\n";
  }
  return c.done();
}

// Observation counts on a coarse grid.
struct Coverage {
  int nx = 16, ny = 0;
  std::vector<int> count;
};

Coverage coverage(const CalibrationResult& r) {
  Coverage cv;
  const double W = r.options.imager_width_px, H = r.options.imager_height_px;
  cv.ny = std::max(2, static_cast<int>(std::lround(cv.nx * H / W)));
  cv.count.assign(static_cast<std::size_t>(cv.nx * cv.ny), 0);
  for (const auto& p : r.residuals) {
    if (p.outlier) continue;
    const int i = std::clamp(static_cast<int>((p.x_px + 0.5) * cv.nx / W), 0, cv.nx - 1);
    const int j = std::clamp(static_cast<int>((p.y_px + 0.5) * cv.ny / H), 0, cv.ny - 1);
    ++cv.count[static_cast<std::size_t>(j * cv.nx + i)];
  }
  return cv;
}

std::string coverage_svg(const CalibrationResult& r) {
  const double W = r.options.imager_width_px, H = r.options.imager_height_px;
  const Coverage cv = coverage(r);
  const int top = std::max(1, *std::max_element(cv.count.begin(), cv.count.end()));
  Canvas c(W, H, "Coverage: inlier corners per cell (white = none, up to " + std::to_string(top) + ")");
  for (int j = 0; j < cv.ny; ++j)
    for (int i = 0; i < cv.nx; ++i) {
      const int n = cv.count[static_cast<std::size_t>(j * cv.nx + i)];
      const double x = c.X(-0.5 + i * W / cv.nx), y = c.Y(-0.5 + j * H / cv.ny);
      c.s << "<rect x='" << x << "' y='" << y << "' width='" << W / cv.nx * c.scale << "' height='"
          << H / cv.ny * c.scale << "' fill='" << (n ? ramp(std::log1p(n) / std::log1p(top)) : "#ffffff")
          << "' stroke='#ccc' stroke-width='0.5'/>\n";
      if (n) c.s << "<text x='" << x + 3 << "' y='" << y + 12 << "' font-size='9'>" << n << "</text>\n";
    }
  return c.done();
}

std::string view_rms_svg(const CalibrationResult& r) {
  const std::size_t n = r.views.size();
  const double nd = static_cast<double>(std::max<std::size_t>(1, n));
  double top = 1e-9;
  for (const auto& v : r.views)
    if (v.used && std::isfinite(v.rms_px)) top = std::max(top, v.rms_px);
  const double bw = std::max(2.0, 900.0 / nd);
  const double height = 300;
  std::ostringstream s;
  s << "<svg xmlns='http://www.w3.org/2000/svg' width='" << bw * nd + 60 << "' height='" << height + 60
    << "' font-family='sans-serif' font-size='12'>\n<text x='10' y='16'>Per-view RMS (px per coordinate, "
       "0 .. "
    << fmt(top) << "); grey: view dropped</text>\n";
  for (std::size_t v = 0; v < n; ++v) {
    const auto& vr = r.views[v];
    const double x = 50 + static_cast<double>(v) * bw;
    if (!vr.used || !std::isfinite(vr.rms_px)) {
      s << "<rect x='" << x << "' y='" << 30 << "' width='" << bw * 0.8 << "' height='" << height
        << "' fill='#ddd'><title>" << vr.image << ": " << vr.reason << "</title></rect>\n";
      continue;
    }
    const double h = height * vr.rms_px / top;
    s << "<rect x='" << x << "' y='" << 30 + height - h << "' width='" << bw * 0.8 << "' height='" << h
      << "' fill='" << ramp(vr.rms_px / top) << "'><title>view " << v << " " << vr.image << ": "
      << fmt(vr.rms_px) << " px, " << vr.noutliers << " outliers</title></rect>\n";
  }
  s << "<line x1='48' y1='" << 30 + height << "' x2='" << 50 + bw * nd << "' y2='" << 30 + height
    << "' stroke='#444'/>\n</svg>\n";
  return s.str();
}

std::string uncertainty_svg(const CalibrationResult& r) {
  const auto& u = r.uncertainty;
  const double W = r.options.imager_width_px, H = r.options.imager_height_px;
  const double top = std::max(1e-9, u.worst_px);
  Canvas c(W, H, "Projection uncertainty (worst-direction stdev, 0 .. " + fmt(top) + " px) at " +
                     (u.range_m > 0 ? fmt(u.range_m) + " m" : std::string("infinity")));
  for (int j = 0; j < u.ny; ++j)
    for (int i = 0; i < u.nx; ++i) {
      const double sd = u.sigma_px[static_cast<std::size_t>(j * u.nx + i)];
      const double x = c.X(-0.5 + i * W / u.nx), y = c.Y(-0.5 + j * H / u.ny);
      c.s << "<rect x='" << x << "' y='" << y << "' width='" << W / u.nx * c.scale << "' height='"
          << H / u.ny * c.scale << "' fill='" << (std::isfinite(sd) ? ramp(sd / top) : "#ffffff")
          << "'><title>" << fmt(sd) << " px</title></rect>\n";
    }
  return c.done();
}

// The two halves' projection difference over the grid; grey where either half did not see the
// board (the fit still used it, weighted by the uncertainty, as mrcal does).
std::string cross_validation_svg(const CalibrationResult& r) {
  const auto& cv = *r.cross_validation;
  const double W = r.options.imager_width_px, H = r.options.imager_height_px;
  // Up to 1 px (mrcal's docs plot diffs so), or 3x the median when that is more.
  const double top = std::max(1.0, 3 * (std::isfinite(cv.median_px) ? cv.median_px : 0.0));
  Canvas c(W, H, "Cross-validation: |projection difference| of the two halves (0 .. " + fmt(top) +
                     " px); faded: not seen by both halves");
  const double sx = (W - 1) / std::max(1, cv.nx - 1), sy = (H - 1) / std::max(1, cv.ny - 1);
  for (int j = 0; j < cv.ny; ++j)
    for (int i = 0; i < cv.nx; ++i) {
      const std::size_t k = static_cast<std::size_t>(j) * cv.nx + i;
      const double d = cv.diff_px[k];
      // The point's cell, clipped to the imager.
      const double x0 = std::max(-0.5, cv.u_px[i] - sx / 2), x1 = std::min(W - 0.5, cv.u_px[i] + sx / 2);
      const double y0 = std::max(-0.5, cv.v_px[j] - sy / 2), y1 = std::min(H - 0.5, cv.v_px[j] + sy / 2);
      c.s << "<rect x='" << c.X(x0) << "' y='" << c.Y(y0) << "' width='" << (x1 - x0) * c.scale << "' height='"
          << (y1 - y0) * c.scale << "' fill='"
          << (std::isfinite(d) ? ramp(d / top) : "#ffffff") << "' fill-opacity='" << (cv.observed[k] ? 1.0 : 0.25)
          << "'><title>" << fmt(d) << " px" << (cv.observed[k] ? "" : " (not seen by both halves)")
          << "</title></rect>\n";
    }
  return c.done();
}

nlohmann::json cross_validation_json(const CrossValidation& cv) {
  using nlohmann::json;
  auto num = [](double x) { return std::isfinite(x) ? json(x) : json(nullptr); };
  json halves = json::array();
  for (const auto& h : cv.halves)
    halves.push_back({{"nviews_used", h.nviews_used}, {"rms_px", num(h.rms_px)}, {"noutliers", h.noutliers},
                      {"ok", h.ok}, {"problems", h.problems}, {"model", h.model_path}});
  json diff = json::array(), expected = json::array(), observed = json::array();
  for (int j = 0; j < cv.ny; ++j) {
    json drow = json::array(), erow = json::array(), orow = json::array();
    for (int i = 0; i < cv.nx; ++i) {
      const std::size_t k = static_cast<std::size_t>(j) * cv.nx + i;
      if (k >= cv.diff_px.size()) break;
      drow.push_back(num(cv.diff_px[k]));
      erow.push_back(num(cv.expected_px[k]));
      orow.push_back(cv.observed[k] != 0);
    }
    diff.push_back(drow);
    expected.push_back(erow);
    observed.push_back(orow);
  }
  return {{"ok", cv.ok}, {"failure", cv.failure}, {"halves", halves}, {"median_px", num(cv.median_px)},
          {"p95_px", num(cv.p95_px)}, {"max_px", num(cv.max_px)}, {"expected_median_px", num(cv.expected_median_px)},
          {"median_all_px", num(cv.median_all_px)}, {"nobserved", cv.nobserved},
          {"weighted_by_uncertainty", cv.weighted_by_uncertainty}, {"r_ba", cv.r_ba}, {"wall_s", cv.wall_s},
          {"grid", {{"u_px", cv.u_px}, {"v_px", cv.v_px}, {"diff_px", diff}, {"expected_px", expected},
                    {"observed", observed}}}};
}

}  // namespace

void ReportOptions::validate() const {
  if (!(edge_fraction > 0 && edge_fraction < 0.5))
    throw InvalidArgument("report: edge_fraction must be in (0, 0.5), got " + format_value(edge_fraction));
  if (!(good_uncertainty_px > 0)) throw InvalidArgument("report: good_uncertainty_px must be > 0");
  if (!(good_cross_validation_px > 0)) throw InvalidArgument("report: good_cross_validation_px must be > 0");
}

Verdict calibration_verdict(const CalibrationResult& r, const ReportOptions& o) {
  o.validate();
  Verdict v;
  v.good = r.ok;
  for (const auto& p : r.problems) {
    v.findings.push_back(p);
  }
  if (!r.ok) v.next_steps.push_back("do not use this model; fix the problems above and solve again");
  // Edges: is anything seen near each edge?
  const double W = r.options.imager_width_px, H = r.options.imager_height_px;
  const double ex = o.edge_fraction * W, ey = o.edge_fraction * H;
  int left = 0, right = 0, top = 0, bottom = 0;
  for (const auto& p : r.residuals) {
    if (p.outlier) continue;
    left += p.x_px < ex;
    right += p.x_px > W - ex;
    top += p.y_px < ey;
    bottom += p.y_px > H - ey;
  }
  const std::string pct = fmt(100 * o.edge_fraction, 3) + " %";
  std::vector<std::string> missing;
  if (!left) missing.push_back("left");
  if (!right) missing.push_back("right");
  if (!top) missing.push_back("top");
  if (!bottom) missing.push_back("bottom");
  if (missing.size() == 4) {
    v.findings.push_back("no observations within " + pct + " of the image edge");
    v.next_steps.push_back("capture views with the board near the edges and corners of the image");
    v.good = false;
  } else if (!missing.empty()) {
    std::string m;
    for (const auto& s : missing) m += (m.empty() ? "" : ", ") + s;
    v.findings.push_back("no observations within " + pct + " of the " + m + " edge");
    v.next_steps.push_back("capture views near the " + m + " edge");
  }
  for (std::size_t i = 0; i < r.views.size(); ++i) {
    const auto& vr = r.views[i];
    if (vr.used && std::isfinite(vr.rms_px) && vr.rms_px > 3 * std::max(r.rms_px, 1e-9) && vr.rms_px > 0.5) {
      v.findings.push_back("view " + std::to_string(i) + " ('" + vr.image + "') is an outlier: RMS " +
                           fmt(vr.rms_px) + " px against " + fmt(r.rms_px) + " px overall");
      v.next_steps.push_back("check view " + std::to_string(i) + " (motion blur, a bent board, wrong corners) and "
                             "drop it if it is bad");
    }
  }
  for (const auto& n : r.notes) {
    if (n.find("frontal") != std::string::npos || n.find("same distance") != std::string::npos) {
      v.findings.push_back(n);
      v.next_steps.push_back(n.substr(n.find(':') + 2));
    }
  }
  const auto& u = r.uncertainty;
  if (u.ok) {
    v.findings.push_back("projection uncertainty " + fmt(u.centre_px, 2) + " px at the centre, " +
                         fmt(u.corners_px, 2) + " px at the corners, " + fmt(u.worst_px, 2) + " px worst (" +
                         (u.range_m > 0 ? "at " + fmt(u.range_m) + " m" : std::string("at infinity")) + ")");
    if (u.worst_px > o.good_uncertainty_px)
      v.next_steps.push_back("the uncertainty reaches " + fmt(u.worst_px, 2) + " px where few corners were "
                             "seen: add views there (see uncertainty.svg and coverage.svg)");
  } else if (r.options.compute_uncertainty) {
    v.findings.push_back("projection uncertainty not computed: " + u.failure);
  }
  if (r.cross_validation) {
    const auto& cv = *r.cross_validation;
    if (cv.ok) {
      v.findings.push_back("cross-validation: the two halves' models (" + std::to_string(cv.halves[0].nviews_used) +
                           " and " + std::to_string(cv.halves[1].nviews_used) + " views) differ by " +
                           fmt(cv.median_px, 2) + " px (median), " + fmt(cv.p95_px, 2) + " px (p95), " +
                           fmt(cv.max_px, 2) + " px (max) where both saw the board" +
                           (std::isfinite(cv.expected_median_px)
                                ? "; their uncertainties predict about " + fmt(cv.expected_median_px, 2) + " px"
                                : std::string()));
      if (cv.median_px > o.good_cross_validation_px)
        v.next_steps.push_back(
            "the halves differ by more than " + fmt(o.good_cross_validation_px, 2) +
            " px: more views (each half has only part of the data), a richer lens model, or a check of the board "
            "and corners (see cross_validation.svg; mrcal-show-projection-diff on the two half models)");
    } else {
      v.findings.push_back("cross-validation not computed: " + cv.failure);
    }
  }
  if (v.good && v.next_steps.empty())
    v.headline = "good: RMS " + fmt(r.rms_px) + " px over " + std::to_string(r.nviews_used) + " views";
  else if (v.good)
    v.headline = "usable: RMS " + fmt(r.rms_px) + " px over " + std::to_string(r.nviews_used) +
                 " views, with the next steps below to improve it";
  else
    v.headline = "not usable as it is: " + (v.findings.empty() ? std::string("see below") : v.findings[0]);
  return v;
}

std::string calibration_json(const CalibrationResult& r, const ReportOptions& o) {
  using nlohmann::json;
  const Verdict v = calibration_verdict(r, o);
  auto num = [](double x) { return std::isfinite(x) ? json(x) : json(nullptr); };
  json j;
  j["ok"] = r.ok;
  j["lensmodel"] = r.model ? r.model->lensmodel_name() : r.options.lensmodel;
  j["rms_px"] = num(r.rms_px);
  // mrcal's own statistic (all measurements, outliers and regularization counted): a peer's figure.
  if (!r.stages.empty()) j["rms_mrcal_px"] = num(r.stages.back().rms_px);
  j["worst_px"] = num(r.worst_px);
  j["noutliers"] = r.noutliers;
  j["nobservations"] = r.nobservations;
  j["nviews_used"] = r.nviews_used;
  j["nviews"] = r.views.size();
  j["wall_s"] = r.wall_s;
  j["seed_focal_px"] = r.options.focal_px;
  j["calobject_warp_m"] = {r.calobject_warp_m[0], r.calobject_warp_m[1]};
  j["problems"] = r.problems;
  j["notes"] = r.notes;
  j["verdict"] = {{"good", v.good}, {"headline", v.headline}, {"findings", v.findings}, {"next_steps", v.next_steps}};
  if (r.model) j["intrinsics"] = r.model->intrinsics();
  json stages = json::array();
  for (const auto& s : r.stages)
    stages.push_back({{"name", s.name}, {"lensmodel", s.lensmodel}, {"solver", s.solver},
                      {"rms_px", num(s.rms_px)}, {"noutliers", s.noutliers}, {"iterations", s.iterations},
                      {"passes", s.passes}, {"wall_s", s.wall_s}});
  j["stages"] = stages;
  json views = json::array();
  for (const auto& vr : r.views)
    views.push_back({{"image", vr.image}, {"used", vr.used}, {"reason", vr.reason}, {"npoints", vr.npoints},
                     {"noutliers", vr.noutliers}, {"rms_px", num(vr.rms_px)}, {"worst_px", num(vr.worst_px)},
                     {"range_m", num(vr.range_m)}, {"tilt_deg", num(vr.tilt_deg)},
                     {"rt_cam_board", vr.rt_cam_board}});
  j["views"] = views;
  const auto& u = r.uncertainty;
  j["uncertainty"] = {{"ok", u.ok}, {"failure", u.failure}, {"range_m", u.range_m},
                      {"observed_pixel_uncertainty_px", num(u.observed_pixel_uncertainty_px)},
                      {"centre_px", num(u.centre_px)}, {"corners_px", num(u.corners_px)},
                      {"worst_px", num(u.worst_px)}, {"wall_s", u.wall_s}};
  if (u.ok) {
    json grid = json::array();
    for (int jj = 0; jj < u.ny; ++jj) {
      json row = json::array();
      for (int i = 0; i < u.nx; ++i) row.push_back(num(u.sigma_px[static_cast<std::size_t>(jj * u.nx + i)]));
      grid.push_back(row);
    }
    j["uncertainty"]["grid"] = {{"u_px", u.u_px}, {"v_px", u.v_px}, {"sigma_px", grid}};
  }
  if (r.cross_validation) j["cross_validation"] = cross_validation_json(*r.cross_validation);
  // Image names are bytes: invalid UTF-8 becomes U+FFFD rather than a type_error.
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

void write_calibration_report(const CalibrationResult& r, const std::string& dir, const ReportOptions& o) {
  o.validate();
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw IoError("cannot create report directory '" + dir + "': " + ec.message());
  const Verdict v = calibration_verdict(r, o);
  write_text(dir + "/report.json", calibration_json(r, o) + "\n");
  write_text(dir + "/residuals.svg", residual_vectors_svg(r));
  write_text(dir + "/residual_magnitudes.svg", residual_magnitudes_svg(r));
  write_text(dir + "/coverage.svg", coverage_svg(r));
  write_text(dir + "/view_rms.svg", view_rms_svg(r));
  if (r.uncertainty.ok) write_text(dir + "/uncertainty.svg", uncertainty_svg(r));
  const bool cv_plot = r.cross_validation && r.cross_validation->ok;
  if (cv_plot) write_text(dir + "/cross_validation.svg", cross_validation_svg(r));

  std::ostringstream md;
  md << "# " << o.title << "\n\n";
  md << "**Verdict: " << v.headline << "**\n\n";
  if (!v.findings.empty()) {
    md << "## Findings\n\n";
    for (const auto& f : v.findings) md << "- " << f << "\n";
    md << "\n";
  }
  if (!v.next_steps.empty()) {
    md << "## Next steps\n\n";
    for (const auto& s : v.next_steps) md << "- " << s << "\n";
    md << "\n";
  }
  md << "## Solve\n\n| | |\n| --- | --- |\n";
  md << "| lens model | `" << (r.model ? r.model->lensmodel_name() : r.options.lensmodel) << "` |\n";
  if (!o.model_path.empty()) md << "| model file | `" << o.model_path << "` |\n";
  md << "| imager | " << r.options.imager_width_px << " x " << r.options.imager_height_px << " |\n";
  md << "| board | " << r.options.object_width_n << " x " << r.options.height_n() << ", spacing "
     << r.options.object_spacing_m << " m |\n";
  md << "| views used | " << r.nviews_used << " of " << r.views.size() << " |\n";
  md << "| RMS (per coordinate, over the inliers) | " << fmt(r.rms_px, 4) << " px |\n";
  if (!r.stages.empty())
    md << "| RMS, mrcal's statistic (all measurements, as mrcal-calibrate-cameras prints) | " << fmt(r.stages.back().rms_px, 4)
       << " px |\n";
  md << "| worst inlier residual | " << fmt(r.worst_px) << " px |\n";
  md << "| outliers | " << r.noutliers << " of " << r.nobservations << " ("
     << fmt(r.nobservations ? 100.0 * r.noutliers / r.nobservations : 0.0) << " %) |\n";
  md << "| board warp | " << fmt(r.calobject_warp_m[0] * 1000) << ", " << fmt(r.calobject_warp_m[1] * 1000)
     << " mm |\n";
  md << "| wall time | " << fmt(r.wall_s) << " s |\n\n";
  md << "| stage | lens model | solver | RMS px | outliers | s |\n| --- | --- | --- | --- | --- | --- |\n";
  for (const auto& s : r.stages)
    md << "| " << s.name << " | `" << s.lensmodel << "` | " << s.solver
       << (s.iterations >= 0 ? " (" + std::to_string(s.iterations) + " steps, " + std::to_string(s.passes) + " passes)" : "")
       << " | " << fmt(s.rms_px, 4) << " | " << s.noutliers << " | " << fmt(s.wall_s) << " |\n";
  md << "\n## Plots\n\n![residual vectors](residuals.svg)\n\n![residual magnitudes](residual_magnitudes.svg)\n\n"
        "![coverage](coverage.svg)\n\n![per-view RMS](view_rms.svg)\n\n";
  if (r.uncertainty.ok) md << "![projection uncertainty](uncertainty.svg)\n\n";
  if (r.cross_validation) {
    const auto& cv = *r.cross_validation;
    md << "## Cross-validation\n\nThe views in two alternating halves, each solved alone; the projection difference "
          "between the two models as mrcal's projection_diff computes it (at infinity, a rotation between the camera "
          "frames fitted "
       << (cv.weighted_by_uncertainty ? "over the imager weighted by the models' uncertainties"
                                      : "within min(W, H)/6 of the centre")
       << ").\n\n| | half 1 | half 2 |\n| --- | --- | --- |\n";
    md << "| views used | " << cv.halves[0].nviews_used << " | " << cv.halves[1].nviews_used << " |\n";
    md << "| RMS px | " << fmt(cv.halves[0].rms_px, 4) << " | " << fmt(cv.halves[1].rms_px, 4) << " |\n";
    md << "| outliers | " << cv.halves[0].noutliers << " | " << cv.halves[1].noutliers << " |\n";
    md << "| model | `" << cv.halves[0].model_path << "` | `" << cv.halves[1].model_path << "` |\n\n";
    if (cv.ok) {
      md << "| difference where both halves saw the board (" << cv.nobserved << " grid points) | |\n| --- | --- |\n"
         << "| median | " << fmt(cv.median_px) << " px |\n| p95 | " << fmt(cv.p95_px) << " px |\n| max | "
         << fmt(cv.max_px) << " px |\n| predicted by the uncertainties (median) | " << fmt(cv.expected_median_px)
         << " px |\n| median over the whole grid | " << fmt(cv.median_all_px) << " px |\n\n"
         << "![cross-validation](cross_validation.svg)\n\n";
    } else {
      md << "Not computed: " << cv.failure << "\n\n";
    }
  }
  if (!r.notes.empty()) {
    md << "## Notes\n\n";
    for (const auto& n : r.notes) md << "- " << n << "\n";
    md << "\n";
  }
  md << "## Views\n\n| # | image | used | points | outliers | RMS px | range m | tilt deg |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- |\n";
  for (std::size_t i = 0; i < r.views.size(); ++i) {
    const auto& vr = r.views[i];
    md << "| " << i << " | " << vr.image << " | " << (vr.used ? "yes" : "no: " + vr.reason) << " | " << vr.npoints
       << " | " << vr.noutliers << " | " << (vr.used ? fmt(vr.rms_px) : "") << " | "
       << (vr.used ? fmt(vr.range_m) : "") << " | " << (vr.used ? fmt(vr.tilt_deg) : "") << " |\n";
  }
  write_text(dir + "/report.md", md.str());
}

}  // namespace skyshade::calib
