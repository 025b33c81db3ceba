// Field calibration fits of the radiometric model: vignetting, colour matrix, ND filter, scale.
#include "skyshade/luminance/radiometry_fit.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>

#include <Eigen/Dense>
#include <nlohmann/json.hpp>

#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::luminance {
namespace {

constexpr double kPi = 3.14159265358979323846;

std::string short_value(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.5g", v);
  return b;
}

std::string percent(double fraction) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3g %%", 100 * fraction);
  return b;
}

// The model with only what turns DN into relative camera signal: levels, response (and, where
// asked, vignetting). The fits work in these units.
RadiometricModel relative_model(const RadiometricModel& m, bool keep_vignetting) {
  RadiometricModel r = m;
  if (!keep_vignetting) r.vignetting.clear();
  r.camera_to_rgb = Eigen::Matrix3d::Identity();
  r.scale = 1;
  r.nd_transmittance = 1;
  r.nd_colour = Eigen::Vector3d::Ones();
  return r;
}

double luminance_of_rgb(const Eigen::Vector3d& rgb) { return 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]; }

// Raw Bayer frames (the model's cfa, 1 channel) as 2x2 superpixels, RGB at the quad centres
// (bin_bayer, as the sky table reads them); other frames as they are. A superpixel (x, y) is
// the imager point (2x + 0.5, 2y + 0.5).
bool is_mosaic(const std::vector<BracketFrame>& frames, const RadiometricModel& m) {
  return m.cfa != "none" && !frames.empty() && frames.front().image.channels == 1;
}
std::vector<BracketFrame> superpixels(const std::vector<BracketFrame>& frames, const RadiometricModel& m) {
  const double cut = m.saturation_dn - MergeOptions{}.saturation_margin * (m.saturation_dn - m.black_level_dn);
  return bin_bayer(frames, cfa_from_string(m.cfa), 0, 0, 0, 0, cut);
}
Eigen::Vector2d to_superpixel(const Eigen::Vector2d& p) { return (p - Eigen::Vector2d::Constant(0.5)) / 2; }

std::string view_name(const std::vector<BracketFrame>& view) {
  return view.empty() ? std::string("(empty)") : "'" + view.front().path + "'";
}

// Luminance weights of the camera channels through a colour matrix (|y^T M|, summing to 1).
Eigen::Vector3d camera_luminance_weights(const Eigen::Matrix3d& camera_to_rgb) {
  const Eigen::RowVector3d y(0.2126, 0.7152, 0.0722);
  Eigen::Vector3d w = (y * camera_to_rgb).transpose().cwiseAbs();
  const double s = w.sum();
  return s > 0 ? Eigen::Vector3d(w / s) : Eigen::Vector3d::Constant(1.0 / 3);
}

// --- Flat field ------------------------------------------------------------------------------

struct RadialCells {
  int rings = 0, sectors = 0, terms = 0;
  // Per cell (ring, sector): pixel count, sum of the basis 1, r^2, .. and of the values per channel.
  std::vector<double> n;
  std::vector<std::array<double, 5>> basis;
  std::vector<Eigen::Vector3d> value;
  RadialCells(int r, int s, int t) : rings(r), sectors(s), terms(t), n(std::size_t(r) * s), basis(n.size()), value(n.size()) {
    for (auto& b : basis) b.fill(0);
    for (auto& v : value) v.setZero();
  }
};

// Least squares of y = b0 (1 + sum a_k r^2k) over cells (cell means of the basis, exact for the
// linear model), weighted by pixel count; returns a_1..a_terms.
std::vector<double> fit_radial(const RadialCells& cells, const std::function<double(const Eigen::Vector3d&)>& channel) {
  const int T = cells.terms + 1;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(T, T);
  Eigen::VectorXd b = Eigen::VectorXd::Zero(T);
  for (std::size_t i = 0; i < cells.n.size(); ++i) {
    if (cells.n[i] < 1) continue;
    Eigen::VectorXd row(T);
    for (int k = 0; k < T; ++k) row[k] = cells.basis[i][std::size_t(k)] / cells.n[i];
    const double y = channel(cells.value[i]) / cells.n[i];
    A += cells.n[i] * row * row.transpose();
    b += cells.n[i] * y * row;
  }
  const Eigen::VectorXd x = A.ldlt().solve(b);
  std::vector<double> a;
  for (int k = 1; k < T; ++k) a.push_back(x[k] / x[0]);
  return a;
}

double poly_at(const std::vector<double>& a, double r) {
  double v = 1, r2 = r * r, p = 1;
  for (double c : a) p *= r2, v += c * p;
  return v;
}

// Each view merged, its centre level per channel, and the mean of the views normalised by it.
struct FlatViews {
  int W = 0, H = 0;
  std::vector<Eigen::Vector3d> mean;      // per pixel, normalised
  std::vector<std::uint8_t> dark;         // dark in some view
  std::vector<std::vector<std::uint8_t>> clipped;
  std::vector<Eigen::Vector3d> level;     // per view
};

FlatViews merge_views(const std::vector<std::vector<BracketFrame>>& views, const RadiometricModel& rel,
                      const Eigen::Vector2d& centre) {
  FlatViews out;
  for (std::size_t v = 0; v < views.size(); ++v) {
    const MergeResult r = merge_bracket(views[v], rel);
    if (v == 0) {
      out.W = r.radiance.width, out.H = r.radiance.height;
      out.mean.assign(r.radiance.pixel_count(), Eigen::Vector3d::Zero());
      out.dark.assign(r.radiance.pixel_count(), 0);
    } else if (r.radiance.width != out.W || r.radiance.height != out.H) {
      throw InvalidArgument("flat field: view " + view_name(views[v]) + " is " + std::to_string(r.radiance.width) + "x" +
                            std::to_string(r.radiance.height) + ", unlike " + view_name(views[0]) + " (" +
                            std::to_string(out.W) + "x" + std::to_string(out.H) + ")");
    }
    // Centre level: mean over a disc of 5 % of the shorter side, valid pixels only.
    const double rc = std::max(2.0, 0.05 * std::min(out.W, out.H));
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    double n = 0;
    for (int y = std::max(0, int(centre.y() - rc)); y <= std::min(out.H - 1, int(centre.y() + rc) + 1); ++y)
      for (int x = std::max(0, int(centre.x() - rc)); x <= std::min(out.W - 1, int(centre.x() + rc) + 1); ++x) {
        const std::size_t p = std::size_t(y) * std::size_t(out.W) + std::size_t(x);
        if (std::hypot(x - centre.x(), y - centre.y()) > rc || r.clipped[p] || r.dark[p]) continue;
        const float* L = r.radiance.pixel(x, y);
        sum += rgb_of(L), n += 1;
      }
    if (n < 4 || !(sum.minCoeff() > 0))
      throw InvalidArgument("flat field: view " + view_name(views[v]) +
                            " has no valid signal at the centre (clipped or dark there): expose it at about half scale");
    const Eigen::Vector3d level = sum / n;
    out.level.push_back(level);
    for (std::size_t p = 0; p < out.mean.size(); ++p) {
      const float* L = r.radiance.data.data() + 3 * p;
      out.mean[p] += Eigen::Vector3d(double(L[0]) / level[0], double(L[1]) / level[1], double(L[2]) / level[2]) / double(views.size());
      out.dark[p] |= r.dark[p];
    }
    out.clipped.push_back(r.clipped);
  }
  return out;
}

void check_vignetting_range(const Vignetting& v, int terms) {
  static const char* kNames[] = {"R", "G", "B"};
  for (int c = -1; c < (v.per_channel() ? 3 : 0); ++c)
    for (int s = 0; s <= 150; ++s) {
      const double r = s / 100.0, value = poly_at(c < 0 ? v.coefficients : v.channel_coefficients[std::size_t(c)], r);
      if (!(value >= 1e-6 && value <= 1e6))
        throw InvalidArgument("flat field: the fitted " + std::string(c < 0 ? "" : kNames[c]) + (c < 0 ? "" : " ") +
                              "falloff gives v(r = " + short_value(r) + ") = " + short_value(value) +
                              " (the model needs v in [1e-6, 1e6] up to r = 1.5); with " + std::to_string(terms) +
                              " terms the polynomial runs away beyond the data: fit fewer terms or give a larger radius");
    }
}

}  // namespace

void FlatFieldOptions::validate() const {
  auto bad = [](const std::string& f, double v, const std::string& why) {
    throw InvalidArgument("flat field options: " + f + " = " + format_value(v) + " " + why);
  };
  if (std::isfinite(centre_px.x()) != std::isfinite(centre_px.y())) bad("centre_px", centre_px.x(), "must be two numbers or none");
  if (!std::isfinite(radius_px) || radius_px < 0) bad("radius_px", radius_px, "must be >= 0 (0 = automatic)");
  if (terms < 1 || terms > 4) bad("terms", terms, "must be in [1, 4]");
  if (min_frames < 1 || min_frames > 1000) bad("min_frames", min_frames, "must be in [1, 1000]");
  if (!(max_clipped_fraction >= 0 && max_clipped_fraction < 1)) bad("max_clipped_fraction", max_clipped_fraction, "must be in [0, 1)");
  if (!(min_relative_signal > 0 && min_relative_signal < 1)) bad("min_relative_signal", min_relative_signal, "must be in (0, 1)");
  if (!(max_nonuniformity > 0 && max_nonuniformity < 1)) bad("max_nonuniformity", max_nonuniformity, "must be in (0, 1)");
  if (radial_bins < 8 || radial_bins > 4096) bad("radial_bins", radial_bins, "must be in [8, 4096]");
  if (azimuth_sectors < 4 || azimuth_sectors > 360) bad("azimuth_sectors", azimuth_sectors, "must be in [4, 360]");
}

namespace {

// Residuals: rings against the fit (the fit's level b0 is the rings' weighted mean ratio), and
// the azimuthal spread over coarse cells (8 rings' worth each), both relative.
void flat_residuals(const RadialCells& cells, const FlatFieldOptions& o, FlatFieldFit& fit) {
  const auto model_at = [&](const RadialCells& cs, std::size_t i) {
    double v = cs.basis[i][0];
    for (int k = 1; k <= o.terms; ++k) v += fit.vignetting.coefficients[std::size_t(k - 1)] * cs.basis[i][std::size_t(k)];
    return v;  // sum over the cell's pixels of v(r)
  };
  double sy = 0, sm = 0;
  for (std::size_t i = 0; i < cells.n.size(); ++i) sy += cells.value[i].mean(), sm += model_at(cells, i);
  const double level = sy / sm;
  double ss = 0, sn = 0;
  for (int ring = 0; ring < o.radial_bins; ++ring) {
    double y = 0, m = 0, n = 0;
    for (int s = 0; s < o.azimuth_sectors; ++s) {
      const std::size_t i = std::size_t(ring) * std::size_t(o.azimuth_sectors) + std::size_t(s);
      y += cells.value[i].mean(), m += level * model_at(cells, i), n += cells.n[i];
    }
    if (n < 1) continue;
    const double d = y / m - 1;
    ss += n * d * d, sn += n;
    fit.max_residual = std::max(fit.max_residual, std::abs(d));
  }
  fit.rms_residual = std::sqrt(ss / sn);
  const int group = std::max(1, o.radial_bins / 8);
  double su = 0, nu = 0;
  for (int g = 0; g * group < o.radial_bins; ++g)
    for (int s = 0; s < o.azimuth_sectors; ++s) {
      double y = 0, m = 0, n = 0;
      for (int ring = g * group; ring < std::min(o.radial_bins, (g + 1) * group); ++ring) {
        const std::size_t i = std::size_t(ring) * std::size_t(o.azimuth_sectors) + std::size_t(s);
        y += cells.value[i].mean(), m += level * model_at(cells, i), n += cells.n[i];
      }
      if (n < 16) continue;
      const double d = y / m - 1;
      su += n * d * d, nu += n;
    }
  fit.nonuniformity = nu > 0 ? std::sqrt(su / nu) : 0;
}

}  // namespace

FlatFieldFit fit_flat_field(const std::vector<std::vector<BracketFrame>>& views, const RadiometricModel& model,
                            const FlatFieldOptions& o) {
  o.validate();
  model.validate();
  if (views.size() < static_cast<std::size_t>(o.min_frames))
    throw InvalidArgument("flat field: " + std::to_string(views.size()) + " view(s), at least " +
                          std::to_string(o.min_frames) +
                          " needed (an integrating sphere: repeated shots; an overcast sky: evenly spaced headings)");
  if (views.front().empty()) throw InvalidArgument("flat field: view 1 has no frames");
  // Raw Bayer views are fitted on superpixels, the result mapped back to imager pixels.
  const bool mosaic = is_mosaic(views.front(), model);
  std::vector<std::vector<BracketFrame>> binned;
  if (mosaic)
    for (const auto& v : views) binned.push_back(superpixels(v, model));
  const std::vector<std::vector<BracketFrame>>& use = mosaic ? binned : views;
  const Image16& im0 = use.front().front().image;
  Eigen::Vector2d centre = Eigen::Vector2d((im0.width - 1) / 2.0, (im0.height - 1) / 2.0);
  if (std::isfinite(o.centre_px.x())) centre = mosaic ? to_superpixel(o.centre_px) : o.centre_px;
  const FlatViews fv = merge_views(use, relative_model(model, false), centre);
  const int W = fv.W, H = fv.H;
  // Lit pixels: valid in every view and above the signal floor (inside the image circle).
  std::vector<std::uint8_t> lit(fv.mean.size(), 0);
  double r_far = 0;
  std::size_t n_lit = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const std::size_t p = std::size_t(y) * std::size_t(W) + std::size_t(x);
      if (fv.dark[p] || !(fv.mean[p].mean() >= o.min_relative_signal)) continue;
      lit[p] = 1, ++n_lit;
      r_far = std::max(r_far, std::hypot(x - centre.x(), y - centre.y()));
    }
  if (n_lit < 1000)
    throw InvalidArgument("flat field: only " + std::to_string(n_lit) + " pixels are lit in every view (at least 1000)");
  for (std::size_t v = 0; v < views.size(); ++v) {
    std::size_t clipped = 0;
    for (std::size_t p = 0; p < lit.size(); ++p) clipped += lit[p] && fv.clipped[v][p];
    const double f = double(clipped) / double(n_lit);
    if (f > o.max_clipped_fraction)
      throw InvalidArgument("flat field: view " + view_name(views[v]) + " is clipped at " + percent(f) +
                            " of the lit pixels in every exposure (at most " + percent(o.max_clipped_fraction) +
                            "): shorten the exposure");
  }
  const double radius = o.radius_px > 0 ? (mosaic ? o.radius_px / 2 : o.radius_px) : r_far;
  // Clipped pixels of any view leave the fit (their mean is a lower bound).
  RadialCells cells(o.radial_bins, o.azimuth_sectors, o.terms);
  const double r_max = r_far / radius;
  std::size_t used = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const std::size_t p = std::size_t(y) * std::size_t(W) + std::size_t(x);
      if (!lit[p]) continue;
      bool clip = false;
      for (const auto& c : fv.clipped) clip = clip || c[p];
      if (clip) continue;
      const double dx = x - centre.x(), dy = y - centre.y(), r = std::hypot(dx, dy) / radius;
      const int ring = std::min(o.radial_bins - 1, int(r / r_max * o.radial_bins));
      const int sector = std::min(o.azimuth_sectors - 1, int((std::atan2(dy, dx) + kPi) / (2 * kPi) * o.azimuth_sectors));
      const std::size_t i = std::size_t(ring) * std::size_t(o.azimuth_sectors) + std::size_t(sector);
      cells.n[i] += 1;
      double pw = 1;
      for (int k = 0; k <= o.terms; ++k) cells.basis[i][std::size_t(k)] += pw, pw *= r * r;
      cells.value[i] += fv.mean[p];
      ++used;
    }
  FlatFieldFit fit;
  fit.frames = views.size();
  fit.pixels_used = used * (mosaic ? 4 : 1);
  fit.r_max = r_max;
  for (const auto& l : fv.level) fit.frame_level.push_back(l.mean() / fv.level[0].mean());
  fit.vignetting.centre_px = mosaic ? Eigen::Vector2d(2 * centre + Eigen::Vector2d::Constant(0.5)) : centre;
  fit.vignetting.radius_px = mosaic ? 2 * radius : radius;
  fit.vignetting.coefficients = fit_radial(cells, [](const Eigen::Vector3d& v) { return v.mean(); });
  for (int c = 0; c < 3; ++c) fit.channel_coefficients[std::size_t(c)] = fit_radial(cells, [c](const Eigen::Vector3d& v) { return v[c]; });
  // Colour views: each channel's own falloff in the model (mono views have one).
  const bool colour = mosaic || im0.channels == 3;
  if (colour && o.per_channel) fit.vignetting.channel_coefficients = fit.channel_coefficients;
  check_vignetting_range(fit.vignetting, o.terms);
  fit.edge_falloff = poly_at(fit.vignetting.coefficients, r_max);
  for (int s = 0; s <= 100; ++s) {
    const double r = r_max * s / 100, v = poly_at(fit.vignetting.coefficients, r);
    for (int c = 0; c < 3; ++c)
      fit.channel_deviation[c] = std::max(fit.channel_deviation[c], std::abs(poly_at(fit.channel_coefficients[std::size_t(c)], r) / v - 1));
  }
  flat_residuals(cells, o, fit);
  if (fit.nonuniformity > o.max_nonuniformity)
    throw InvalidArgument("flat field: the mean view is not uniform about the centre: azimuthal RMS " +
                          percent(fit.nonuniformity) + " (at most " + percent(o.max_nonuniformity) +
                          "): the source is not uniform, or the headings are too few or not evenly spaced to cancel its gradient");
  return fit;
}

// --- Colour chart ----------------------------------------------------------------------------

void ChartOptions::validate() const {
  auto bad = [](const std::string& f, double v, const std::string& why) {
    throw InvalidArgument("chart options: " + f + " = " + format_value(v) + " " + why);
  };
  if (!(inset >= 0 && inset < 0.5)) bad("inset", inset, "must be in [0, 0.5)");
  if (min_patches < 3 || min_patches > 10000) bad("min_patches", min_patches, "must be in [3, 10000]");
  if (!(max_bad_fraction >= 0 && max_bad_fraction < 1)) bad("max_bad_fraction", max_bad_fraction, "must be in [0, 1)");
  if (!(max_condition > 1 && std::isfinite(max_condition))) bad("max_condition", max_condition, "must be finite and > 1");
  if (!(max_patch_spread > 0 && max_patch_spread <= 10)) bad("max_patch_spread", max_patch_spread, "must be in (0, 10]");
  if (!(max_rms_delta_e > 0 && std::isfinite(max_rms_delta_e))) bad("max_rms_delta_e", max_rms_delta_e, "must be finite and > 0");
}

std::vector<ChartPatch> Chart::colour_checker_24() {
  // X-Rite's published sRGB (D65) values of the ColorChecker Classic, 8 bits, linearised below.
  static const int srgb[24][3] = {{115, 82, 68},   {194, 150, 130}, {98, 122, 157},  {87, 108, 67},   {133, 128, 177},
                                  {103, 189, 170}, {214, 126, 44},  {80, 91, 166},   {193, 90, 99},   {94, 60, 108},
                                  {157, 188, 64},  {224, 163, 46},  {56, 61, 150},   {70, 148, 73},   {175, 54, 60},
                                  {231, 199, 31},  {187, 86, 149},  {8, 133, 161},   {243, 243, 242}, {200, 200, 200},
                                  {160, 160, 160}, {122, 122, 121}, {85, 85, 85},    {52, 52, 52}};
  static const char* names[24] = {"dark skin",    "light skin",   "blue sky",   "foliage",      "blue flower",
                                  "bluish green", "orange",       "purplish blue", "moderate red", "purple",
                                  "yellow green", "orange yellow", "blue",       "green",        "red",
                                  "yellow",       "magenta",      "cyan",       "white 9.5",    "neutral 8",
                                  "neutral 6.5",  "neutral 5",    "neutral 3.5", "black 2"};
  auto linear = [](int v) {
    const double s = v / 255.0;
    return s <= 0.04045 ? s / 12.92 : std::pow((s + 0.055) / 1.055, 2.4);
  };
  std::vector<ChartPatch> out(24);
  for (int i = 0; i < 24; ++i) {
    out[std::size_t(i)].name = names[i];
    out[std::size_t(i)].reference_rgb = {linear(srgb[i][0]), linear(srgb[i][1]), linear(srgb[i][2])};
    out[std::size_t(i)].corners_px.fill(Eigen::Vector2d::Zero());
  }
  return out;
}

namespace {

struct ChartReader {
  const std::string& path;
  [[noreturn]] void fail(const std::string& what) const { throw ParseError(path + ": " + what); }
  double number(const nlohmann::json& j, const std::string& field) const {
    if (!j.is_number() || !std::isfinite(j.get<double>())) fail("field '" + field + "' must be a finite number, got " + j.dump());
    return j.get<double>();
  }
  Eigen::Vector2d point(const nlohmann::json& j, const std::string& field) const {
    if (!j.is_array() || j.size() != 2) fail("field '" + field + "' must be [x, y]");
    return {number(j[0], field + "[0]"), number(j[1], field + "[1]")};
  }
  std::array<Eigen::Vector2d, 4> corners(const nlohmann::json& j, const std::string& field) const {
    if (!j.is_array() || j.size() != 4) fail("field '" + field + "' must be 4 corners [[x, y], ...]");
    std::array<Eigen::Vector2d, 4> c;
    for (std::size_t k = 0; k < 4; ++k) c[k] = point(j[k], field + "[" + std::to_string(k) + "]");
    return c;
  }
  Eigen::Vector3d rgb(const nlohmann::json& j, const std::string& field) const {
    if (!j.is_array() || j.size() != 3) fail("field '" + field + "' must be [r, g, b]");
    const Eigen::Vector3d v(number(j[0], field + "[0]"), number(j[1], field + "[1]"), number(j[2], field + "[2]"));
    if (v.minCoeff() < 0 || v.maxCoeff() > 2) fail("field '" + field + "' must be linear reflectances in [0, 2]");
    return v;
  }
  void only_keys(const nlohmann::json& j, const std::string& where, std::initializer_list<const char*> keys) const {
    for (const auto& item : j.items()) {
      bool known = false;
      for (const char* k : keys) known = known || item.key() == k;
      if (!known) fail("unknown field '" + item.key() + "' in " + where);
    }
  }
};

// Patches of a rows x cols grid whose outer corners are given: each patch the bilinear image of
// its cell (patch and gap alike: the inset keeps the sampling inside the patch).
std::vector<ChartPatch> grid_patches(const std::array<Eigen::Vector2d, 4>& q, int rows, int cols) {
  auto at = [&](double u, double v) { return Eigen::Vector2d((1 - v) * ((1 - u) * q[0] + u * q[1]) + v * ((1 - u) * q[3] + u * q[2])); };
  std::vector<ChartPatch> out;
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      ChartPatch p;
      const double u0 = double(c) / cols, u1 = double(c + 1) / cols, v0 = double(r) / rows, v1 = double(r + 1) / rows;
      p.corners_px = {at(u0, v0), at(u1, v0), at(u1, v1), at(u0, v1)};
      out.push_back(p);
    }
  return out;
}

}  // namespace

Chart Chart::load(const std::string& path) {
  const ChartReader r{path};
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(read_regular_file(path, 4u << 20, "chart"));
  } catch (const nlohmann::json::exception& e) {
    r.fail(std::string("not valid JSON (") + e.what() + ")");
  }
  if (!j.is_object()) r.fail("not a JSON object");
  r.only_keys(j, "the chart", {"patches", "grid", "rgb", "names"});
  Chart chart;
  if (j.contains("patches") == j.contains("grid")) r.fail("give either 'patches' or 'grid'");
  if (j.contains("patches")) {
    if (j.contains("rgb") || j.contains("names")) r.fail("'rgb' and 'names' go with 'grid'; each patch has its own");
    const auto& ps = j["patches"];
    if (!ps.is_array() || ps.empty()) r.fail("field 'patches' must be a non-empty array");
    for (std::size_t i = 0; i < ps.size(); ++i) {
      const std::string at = "patches[" + std::to_string(i) + "]";
      if (!ps[i].is_object()) r.fail("field '" + at + "' must be an object");
      r.only_keys(ps[i], at, {"name", "corners_px", "rgb"});
      if (!ps[i].contains("corners_px") || !ps[i].contains("rgb")) r.fail("field '" + at + "' needs corners_px and rgb");
      ChartPatch p;
      p.name = ps[i].contains("name") && ps[i]["name"].is_string() ? ps[i]["name"].get<std::string>() : at;
      p.corners_px = r.corners(ps[i]["corners_px"], at + ".corners_px");
      p.reference_rgb = r.rgb(ps[i]["rgb"], at + ".rgb");
      chart.patches.push_back(p);
    }
    return chart;
  }
  const auto& g = j["grid"];
  if (!g.is_object()) r.fail("field 'grid' must be an object");
  r.only_keys(g, "grid", {"corners_px", "rows", "cols"});
  if (!g.contains("corners_px") || !g.contains("rows") || !g.contains("cols")) r.fail("field 'grid' needs corners_px, rows and cols");
  for (const char* k : {"rows", "cols"})
    if (!g[k].is_number_integer() || g[k].get<long long>() < 1 || g[k].get<long long>() > 100)
      r.fail(std::string("field 'grid.") + k + "' must be an integer in [1, 100]");
  const int rows = g["rows"].get<int>(), cols = g["cols"].get<int>();
  chart.patches = grid_patches(r.corners(g["corners_px"], "grid.corners_px"), rows, cols);
  const std::size_t n = chart.patches.size();
  if (j.contains("rgb")) {
    const auto& c = j["rgb"];
    if (!c.is_array() || c.size() != n) r.fail("field 'rgb' must hold rows x cols = " + std::to_string(n) + " [r, g, b]");
    for (std::size_t i = 0; i < n; ++i) chart.patches[i].reference_rgb = r.rgb(c[i], "rgb[" + std::to_string(i) + "]");
  } else if (n == 24) {
    const std::vector<ChartPatch> cc = colour_checker_24();
    for (std::size_t i = 0; i < n; ++i) chart.patches[i].reference_rgb = cc[i].reference_rgb, chart.patches[i].name = cc[i].name;
  } else {
    r.fail("no 'rgb' given: the ColorChecker's values need a 4 x 6 grid, this one has " + std::to_string(n) + " patches");
  }
  if (j.contains("names")) {
    const auto& nm = j["names"];
    if (!nm.is_array() || nm.size() != n) r.fail("field 'names' must hold rows x cols = " + std::to_string(n) + " strings");
    for (std::size_t i = 0; i < n; ++i) {
      if (!nm[i].is_string()) r.fail("field 'names[" + std::to_string(i) + "]' must be a string");
      chart.patches[i].name = nm[i].get<std::string>();
    }
  }
  for (std::size_t i = 0; i < n; ++i)
    if (chart.patches[i].name.empty()) chart.patches[i].name = "patch " + std::to_string(i + 1);
  return chart;
}

Eigen::Vector3d lab_of_linear_rgb(const Eigen::Vector3d& rgb) {
  Eigen::Matrix3d M;
  M << 0.4124564, 0.3575761, 0.1804375, 0.2126729, 0.7151522, 0.0721750, 0.0193339, 0.1191920, 0.9503041;
  const Eigen::Vector3d xyz = M * rgb, white = M * Eigen::Vector3d::Ones();
  auto f = [](double t) { return t > 216.0 / 24389 ? std::cbrt(t) : (24389.0 / 27 * t + 16) / 116; };
  const double fx = f(xyz[0] / white[0]), fy = f(xyz[1] / white[1]), fz = f(xyz[2] / white[2]);
  return {116 * fy - 16, 500 * (fx - fy), 200 * (fy - fz)};
}

namespace {

// The patch's mean camera signal over its inset interior; refuses a patch off the image,
// saturated or too dark.
PatchResidual sample_patch(const ChartPatch& patch, const MergeResult& r, const ChartOptions& o,
                           std::vector<std::uint8_t>& mark) {
  const int W = r.radiance.width, H = r.radiance.height;
  for (const Eigen::Vector2d& c : patch.corners_px)
    if (!(c.x() >= -0.5 && c.y() >= -0.5 && c.x() <= W - 0.5 && c.y() <= H - 0.5))
      throw InvalidArgument("chart not found: patch '" + patch.name + "' has a corner at (" + format_value(c.x()) + ", " +
                            format_value(c.y()) + "), outside the " + std::to_string(W) + "x" + std::to_string(H) +
                            " image (check the chart file's corners against this image)");
  const auto& q = patch.corners_px;
  const double side = std::max({(q[1] - q[0]).norm(), (q[2] - q[1]).norm(), (q[3] - q[2]).norm(), (q[0] - q[3]).norm()});
  const int n = std::clamp(int(std::ceil(2 * side)), 2, 4096);
  std::vector<std::size_t> pixels;
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      const double u = o.inset + (1 - 2 * o.inset) * (i + 0.5) / n, v = o.inset + (1 - 2 * o.inset) * (j + 0.5) / n;
      const Eigen::Vector2d p = (1 - v) * ((1 - u) * q[0] + u * q[1]) + v * ((1 - u) * q[3] + u * q[2]);
      const int x = std::clamp(int(std::lround(p.x())), 0, W - 1), y = std::clamp(int(std::lround(p.y())), 0, H - 1);
      const std::size_t k = std::size_t(y) * std::size_t(W) + std::size_t(x);
      if (!mark[k]) mark[k] = 1, pixels.push_back(k);
    }
  PatchResidual out;
  out.name = patch.name;
  out.reference = patch.reference_rgb;
  std::size_t clipped = 0, dark = 0;
  std::vector<double> level;  // each valid pixel's channel sum, for the patch's spread
  for (const std::size_t k : pixels) {
    mark[k] = 0;
    clipped += r.clipped[k], dark += r.dark[k];
    if (r.clipped[k] || r.dark[k]) continue;
    const float* L = r.radiance.data.data() + 3 * k;
    out.camera += rgb_of(L);
    level.push_back(double(L[0]) + double(L[1]) + double(L[2]));
    ++out.pixels;
  }
  if (pixels.size() < 4)
    throw InvalidArgument("chart not found: patch '" + patch.name + "' covers " + std::to_string(pixels.size()) +
                          " pixels inside its inset (at least 4): the chart is too small in the image");
  const double fc = double(clipped) / double(pixels.size()), fd = double(dark) / double(pixels.size());
  if (fc > o.max_bad_fraction)
    throw InvalidArgument("chart: patch '" + patch.name + "' is saturated: " + percent(fc) +
                          " of its pixels clipped in every exposure (add a shorter exposure)");
  if (fd > o.max_bad_fraction || out.pixels == 0)
    throw InvalidArgument("chart: patch '" + patch.name + "' is too dark: " + percent(fd) +
                          " of its pixels below the noise floor in every exposure (add a longer exposure or more light)");
  out.camera /= double(out.pixels);
  if (!(out.camera.minCoeff() > 0))
    throw InvalidArgument("chart: patch '" + patch.name + "' measures a non-positive channel (" +
                          format_value(out.camera.minCoeff()) + "): too dark");
  auto mid = level.begin() + std::ptrdiff_t(level.size() / 2);
  std::nth_element(level.begin(), mid, level.end());
  const double median = *mid;
  for (double& l : level) l = std::abs(l - median);
  std::nth_element(level.begin(), mid, level.end());
  out.spread = median > 0 ? 1.4826 * *mid / median : 0;
  if (out.spread > o.max_patch_spread)
    throw InvalidArgument("chart not found: patch '" + patch.name + "' is not uniform: its pixels spread by " +
                          percent(out.spread) + " (at most " + percent(o.max_patch_spread) +
                          "): the grid is shifted or turned off the chart's patches (check the chart file's corners)");
  return out;
}

}  // namespace

ColourFit fit_colour_matrix(const std::vector<BracketFrame>& frames, const Chart& chart, const RadiometricModel& model,
                            const ChartOptions& o) {
  o.validate();
  model.validate();
  if (chart.patches.size() < static_cast<std::size_t>(o.min_patches))
    throw InvalidArgument("chart: " + std::to_string(chart.patches.size()) + " patches, at least " +
                          std::to_string(o.min_patches) + " needed");
  if (!frames.empty() && frames.front().image.channels != 3 && !is_mosaic(frames, model))
    throw InvalidArgument("chart: frame '" + frames.front().path + "' has " + std::to_string(frames.front().image.channels) +
                          " channel(s) and the model's cfa is none: a colour matrix needs RGB or raw Bayer frames");
  // Raw Bayer: superpixels, the patch corners and the vignetting in their coordinates.
  const bool mosaic = is_mosaic(frames, model);
  const MergeResult r = mosaic ? merge_bracket(superpixels(frames, model), binned_radiometry(relative_model(model, true)))
                               : merge_bracket(frames, relative_model(model, true));
  std::vector<std::uint8_t> mark(r.radiance.pixel_count(), 0);
  ColourFit fit;
  for (const ChartPatch& p : chart.patches) {
    if (!(p.reference_rgb.allFinite() && p.reference_rgb.minCoeff() >= 0 && p.reference_rgb.maxCoeff() <= 2))
      throw InvalidArgument("chart: patch '" + p.name + "' reference rgb must be finite and in [0, 2]");
    ChartPatch q = p;
    if (mosaic)
      for (auto& c : q.corners_px) c = to_superpixel(c);
    fit.patches.push_back(sample_patch(q, r, o, mark));
  }
  // Weighted least squares M c ~ reference, relative errors (weight 1 / luminance of the reference).
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero(), B = Eigen::Matrix3d::Zero();
  for (const PatchResidual& p : fit.patches) {
    const double w = 1 / std::max(0.01, luminance_of_rgb(p.reference));
    A += w * p.camera * p.camera.transpose();
    B += w * p.reference * p.camera.transpose();
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(A);
  const double condition = eig.eigenvalues().maxCoeff() / std::max(eig.eigenvalues().minCoeff(), 1e-300);
  if (!(condition <= o.max_condition))
    throw InvalidArgument("chart: the patches' colours are too alike to fit a 3x3 matrix (condition number " +
                          short_value(condition) + ", at most " + format_value(o.max_condition) +
                          "): the chart needs saturated colours, not only greys");
  const Eigen::Matrix3d Ainv = A.inverse();
  Eigen::Matrix3d M = B * Ainv;
  if (o.white_balance) {
    // Each row's least squares under the constraint row . c_w = reference_w (Lagrange).
    Eigen::Vector3d cw = Eigen::Vector3d::Zero(), rw = Eigen::Vector3d::Zero();
    int n = 0;
    for (const PatchResidual& p : fit.patches) {
      const double g = p.reference[1];
      if (g > 0 && std::abs(p.reference[0] - g) <= 0.02 * g && std::abs(p.reference[2] - g) <= 0.02 * g)
        cw += p.camera, rw += p.reference, ++n;
    }
    if (n == 0) throw InvalidArgument("chart: white balance asked, but no patch is neutral (reference r = g = b within 2 %)");
    const Eigen::Vector3d k = Ainv * cw;
    M += (rw - M * cw) * k.transpose() / cw.dot(k);
    fit.white_balanced = true;
  }
  double se = 0, sr = 0, y_old = 0, y_new = 0;
  for (PatchResidual& p : fit.patches) {
    p.fitted = M * p.camera;
    p.delta_e = (lab_of_linear_rgb(p.fitted) - lab_of_linear_rgb(p.reference)).norm();
    se += p.delta_e * p.delta_e;
    sr += (p.fitted - p.reference).squaredNorm();
    fit.max_delta_e = std::max(fit.max_delta_e, p.delta_e);
    y_old += luminance_of_rgb(model.camera_to_rgb * p.camera);
    y_new += luminance_of_rgb(p.fitted);
  }
  fit.rms_delta_e = std::sqrt(se / double(fit.patches.size()));
  if (!(fit.rms_delta_e <= o.max_rms_delta_e))
    throw InvalidArgument("chart not found: the fitted patches miss their reference colours by dE*ab " +
                          short_value(fit.rms_delta_e) + " rms (at most " + format_value(o.max_rms_delta_e) +
                          "): the grid is on the wrong patches (turned, mirrored, or another chart)");
  fit.rms_rgb = std::sqrt(sr / double(3 * fit.patches.size()));
  if (!(y_old > 0 && y_new > 0))
    throw InvalidArgument("chart: the patches' luminance is not positive through the " + std::string(y_old > 0 ? "fitted" : "model's") +
                          " colour matrix");
  fit.camera_to_rgb = M * (y_old / y_new);
  return fit;
}

// --- ND filter -------------------------------------------------------------------------------

void NdOptions::validate() const {
  if (min_pixels < 1) throw InvalidArgument("nd options: min_pixels = 0 (must be >= 1)");
  if (!(max_spread > 0 && max_spread < 10)) throw InvalidArgument("nd options: max_spread = " + format_value(max_spread) + " must be in (0, 10)");
}

NdFit fit_nd_filter(const std::vector<BracketFrame>& with_nd, const std::vector<BracketFrame>& without_nd,
                    const RadiometricModel& model, const NdOptions& o) {
  o.validate();
  model.validate();
  const bool mosaic = is_mosaic(with_nd, model) && is_mosaic(without_nd, model);
  const RadiometricModel rel = mosaic ? binned_radiometry(relative_model(model, true)) : relative_model(model, true);
  const MergeResult a = merge_bracket(mosaic ? superpixels(with_nd, model) : with_nd, rel);
  const MergeResult b = merge_bracket(mosaic ? superpixels(without_nd, model) : without_nd, rel);
  if (a.radiance.width != b.radiance.width || a.radiance.height != b.radiance.height)
    throw InvalidArgument("nd: the bracket with the filter (" + view_name(with_nd) + ", " + std::to_string(a.radiance.width) +
                          "x" + std::to_string(a.radiance.height) + ") and without (" + view_name(without_nd) + ", " +
                          std::to_string(b.radiance.width) + "x" + std::to_string(b.radiance.height) + ") differ in size");
  NdFit fit;
  fit.pixels = a.radiance.pixel_count();
  Eigen::Vector3d sa = Eigen::Vector3d::Zero(), sb = Eigen::Vector3d::Zero();
  std::vector<std::size_t> valid;
  for (std::size_t p = 0; p < fit.pixels; ++p) {
    fit.with_clipped += a.clipped[p], fit.with_dark += a.dark[p];
    fit.without_clipped += b.clipped[p], fit.without_dark += b.dark[p];
    if (a.clipped[p] || a.dark[p] || b.clipped[p] || b.dark[p]) continue;
    const float* La = a.radiance.data.data() + 3 * p;
    const float* Lb = b.radiance.data.data() + 3 * p;
    sa += rgb_of(La);
    sb += rgb_of(Lb);
    valid.push_back(p);
  }
  fit.pixels_valid = valid.size();
  if (valid.size() < o.min_pixels)
    throw InvalidArgument("nd: the brackets with and without the filter do not overlap in valid range: " +
                          std::to_string(valid.size()) + " pixels valid in both (at least " + std::to_string(o.min_pixels) +
                          "); with the filter " + std::to_string(fit.with_clipped) + " clipped, " + std::to_string(fit.with_dark) +
                          " dark; without " + std::to_string(fit.without_clipped) + " clipped, " +
                          std::to_string(fit.without_dark) + " dark (of " + std::to_string(fit.pixels) +
                          "): lengthen the exposures with the filter or shorten those without");
  fit.transmittance = sa.cwiseQuotient(sb);
  // Robust spread of the per-pixel ratios (every k-th valid pixel, at most ~200 000).
  const std::size_t step = std::max<std::size_t>(1, valid.size() / 200000);
  for (int c = 0; c < 3; ++c) {
    std::vector<double> ratio;
    for (std::size_t i = 0; i < valid.size(); i += step) {
      const double den = double(b.radiance.data[3 * valid[i] + std::size_t(c)]);
      if (den > 0) ratio.push_back(double(a.radiance.data[3 * valid[i] + std::size_t(c)]) / den);
    }
    if (ratio.empty()) continue;
    auto mid = ratio.begin() + std::ptrdiff_t(ratio.size() / 2);
    std::nth_element(ratio.begin(), mid, ratio.end());
    const double med = *mid;
    for (double& v : ratio) v = std::abs(v - med);
    std::nth_element(ratio.begin(), mid, ratio.end());
    fit.spread[c] = med > 0 ? 1.4826 * *mid / med : 0;
  }
  const char* channel[3] = {"R", "G", "B"};
  for (int c = 0; c < 3; ++c) {
    if (!(fit.transmittance[c] > 0 && fit.transmittance[c] <= 1.02))
      throw InvalidArgument("nd: channel " + std::string(channel[c]) + " transmits " + short_value(fit.transmittance[c]) +
                            " (must be in (0, 1.02]): are the brackets with and without the filter swapped, or their exposures wrong?");
    if (fit.spread[c] > o.max_spread)
      throw InvalidArgument("nd: channel " + std::string(channel[c]) + "'s per-pixel ratios spread by " + percent(fit.spread[c]) +
                            " (at most " + percent(o.max_spread) + "): the scene changed between the brackets");
  }
  if (!mosaic && with_nd.front().image.channels == 1) fit.transmittance.setConstant(fit.transmittance[0]);  // mono
  const Eigen::Vector3d w = camera_luminance_weights(model.camera_to_rgb);
  fit.mean_transmittance = std::min(1.0, w.dot(fit.transmittance));
  fit.colour = fit.transmittance / fit.mean_transmittance;
  return fit;
}

// --- Luxmeter --------------------------------------------------------------------------------

void LuxmeterOptions::validate() const {
  if (!(max_factor == 0 || (max_factor > 1 && std::isfinite(max_factor))))
    throw InvalidArgument("luxmeter options: max_factor = " + format_value(max_factor) + " must be 0 (no check) or > 1");
  if (!(min_coverage >= 0 && min_coverage <= 1))
    throw InvalidArgument("luxmeter options: min_coverage = " + format_value(min_coverage) + " must be in [0, 1]");
}

LuxmeterFit fit_scale_to_luxmeter(const SkyMeasurement& m, const Dome& dome, double previous_scale, double lux,
                                  const LuxmeterOptions& o) {
  o.validate();
  if (!(std::isfinite(lux) && lux > 0)) throw InvalidArgument("luxmeter: reading " + short_value(lux) + " lux must be finite and > 0");
  if (!(std::isfinite(previous_scale) && previous_scale > 0))
    throw InvalidArgument("luxmeter: the model's scale " + short_value(previous_scale) + " must be finite and > 0");
  if (m.coverage.size() != dome.size())
    throw InvalidArgument("luxmeter: the measurement has " + std::to_string(m.coverage.size()) + " cells, the dome " +
                          std::to_string(dome.size()));
  LuxmeterFit fit;
  fit.previous_scale = previous_scale;
  fit.luxmeter_lux = lux;
  double seen = 0, all = 0;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const double w = dome.cell(i).solid_angle_sr * std::max(0.0, dome.cell(i).dir_enu.z());
    seen += w * std::clamp(m.coverage[i], 0.0, 1.0), all += w;
  }
  fit.coverage = all > 0 ? seen / all : 0;
  if (fit.coverage < o.min_coverage)
    throw InvalidArgument("luxmeter: the frames see " + percent(fit.coverage) + " of the cosine-weighted upper hemisphere (at least " +
                          percent(o.min_coverage) + "): coverage incomplete, the illuminance would be extrapolated");
  fit.sun_visible = m.sun.visible;
  if (m.sun.visible && (m.sun.clipped || m.sun.estimated))
    throw InvalidArgument("luxmeter: the sun is clipped in every exposure, so its illuminance (" + short_value(m.sun.illuminance_lux) +
                          " lux normal) is a clear-sky estimate, not a measurement: add a shorter exposure or the ND filter");
  fit.frames_lux = m.horizontal_illuminance_lux;
  fit.frames_sky_lux = m.horizontal_illuminance_sky_lux;
  fit.frames_sun_lux = fit.frames_lux - fit.frames_sky_lux;
  if (!(std::isfinite(fit.frames_lux) && fit.frames_lux > 0))
    throw InvalidArgument("luxmeter: the frames measure a horizontal illuminance of " + short_value(fit.frames_lux) +
                          " (must be > 0)");
  fit.ratio = fit.frames_lux / lux;
  if (o.max_factor > 0 && (fit.ratio > o.max_factor || fit.ratio < 1 / o.max_factor))
    throw InvalidArgument("luxmeter: the reading " + short_value(lux) + " lux disagrees with the frames' " +
                          short_value(fit.frames_lux) + " lux (factor " + short_value(std::max(fit.ratio, 1 / fit.ratio)) +
                          ", at most " + short_value(o.max_factor) +
                          "): check the unit (lux, not klux), that the luxmeter was level, unshaded and read with the "
                          "frames, and the model's present scale");
  fit.scale = previous_scale / fit.ratio;
  return fit;
}

void apply(const FlatFieldFit& fit, RadiometricModel& model) { model.vignetting = fit.vignetting; }
void apply(const ColourFit& fit, RadiometricModel& model) { model.camera_to_rgb = fit.camera_to_rgb; }
void apply(const NdFit& fit, RadiometricModel& model) {
  model.nd_transmittance = fit.mean_transmittance;
  model.nd_colour = fit.colour;
}
void apply(const LuxmeterFit& fit, RadiometricModel& model) { model.scale = fit.scale; }

}  // namespace skyshade::luminance
