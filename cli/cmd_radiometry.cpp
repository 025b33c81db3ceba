// skyshade radiometry calibrate | merge: the sky camera's radiometric model from a bracket, its
// field calibration fits (flat field, chart, ND filter, luxmeter: luminance/radiometry_fit.hpp),
// and brackets merged into calibrated float radiance (OpenEXR).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/image.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/luminance/radiometry_fit.hpp"
#include "skyshade/luminance/sky_cells.hpp"

namespace skyshade::cli {
namespace {

using luminance::BracketFrame;
using luminance::RadiometricModel;

// Saturation when not given: the smallest 2^b - 1 (b = 8, 10, 12, 14, 16) holding every DN seen.
double guess_saturation(const std::vector<BracketFrame>& frames) {
  std::uint16_t top = 0;
  for (const auto& f : frames)
    for (const std::uint16_t v : f.image.data) top = std::max(top, v);
  for (int bits : {8, 10, 12, 14}) {
    const double full = std::ldexp(1.0, bits) - 1;
    if (top <= full) return full;
  }
  return 65535;
}

void levels(const Args& args, const std::vector<BracketFrame>& frames, RadiometricModel& m, bool& guessed) {
  m.black_level_dn = args.number_or("black-level", m.black_level_dn, Range::non_negative());
  guessed = !args.value("saturation");
  m.saturation_dn = guessed ? guess_saturation(frames) : args.number("saturation", Range::positive());
  if (!(m.saturation_dn > m.black_level_dn))
    throw UsageError("--saturation (" + format_value(m.saturation_dn) + ") must exceed --black-level (" +
                     format_value(m.black_level_dn) + ")");
}

int calibrate(const Args& args) {
  const std::string out = args.required("out");
  const std::vector<BracketFrame> frames = luminance::read_bracket_csv(args.required("bracket"));
  RadiometricModel m;
  bool guessed = false;
  levels(args, frames, m, guessed);
  m.nd_transmittance = args.number_or("nd", m.nd_transmittance, Range{0, 1, true});
  m.read_noise_dn = args.number_or("read-noise", m.read_noise_dn, Range::non_negative());
  m.gain_e_per_dn = args.number_or("gain-e-per-dn", m.gain_e_per_dn, Range::positive());
  const bool has_lum = args.value("reference-luminance").has_value(), has_px = args.value("reference-pixel").has_value();
  if (has_lum != has_px) throw UsageError("--reference-luminance and --reference-pixel go together");

  luminance::RecoverOptions o;
  o.black_level_dn = m.black_level_dn;
  o.saturation_dn = m.saturation_dn;
  o.knots = args.int_or("knots", o.knots, 2, 2500);
  o.lambda = args.number_or("lambda", o.lambda, Range::non_negative());
  const bool linear = args.flag("linear");
  luminance::RecoverReport fit;
  if (linear) {
    fit = luminance::evaluate_inverse_response(frames, {}, o);  // how well the data fit "linear"
  } else {
    m.inverse_response = luminance::recover_inverse_response(frames, o, &fit);
  }

  double reference_luminance = 0, merged_luminance = 0;
  int ref_u = 0, ref_v = 0;
  if (has_lum) {
    reference_luminance = args.number("reference-luminance");
    if (!(reference_luminance > 0)) throw UsageError("--reference-luminance must be > 0 (cd/m^2)");
    const std::vector<double> uv = parse_number_list(*args.value("reference-pixel"), "--reference-pixel");
    if (uv.size() != 2) throw UsageError("--reference-pixel takes U,V");
    const int W = frames[0].image.width, H = frames[0].image.height;
    // Pixel (0, 0) is the centre of the top-left pixel: the nearest pixel is the rounded value.
    ref_u = static_cast<int>(std::lround(uv[0]));
    ref_v = static_cast<int>(std::lround(uv[1]));
    if (ref_u < 0 || ref_v < 0 || ref_u >= W || ref_v >= H)
      throw UsageError("--reference-pixel " + *args.value("reference-pixel") + " lies outside the " + std::to_string(W) +
                       "x" + std::to_string(H) + " image");
    m.scale = 1;
    const luminance::MergeResult r = luminance::merge_bracket(frames, m);
    const std::size_t p = static_cast<std::size_t>(ref_v) * static_cast<std::size_t>(W) + static_cast<std::size_t>(ref_u);
    if (r.clipped[p] || r.dark[p])
      throw InvalidArgument("reference pixel " + std::to_string(ref_u) + "," + std::to_string(ref_v) + " is " +
                            (r.clipped[p] ? "clipped" : "below the noise floor") + " in every exposure");
    merged_luminance = luminance::luminance_of(r.radiance.pixel(ref_u, ref_v));
    if (!(merged_luminance > 0))
      throw InvalidArgument("reference pixel merges to luminance " + format_value(merged_luminance) + " (must be > 0)");
    m.scale = reference_luminance / merged_luminance;
  }
  m.save(out);

  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["out"] = out;
    j["frames"] = frames.size();
    j["black_level_dn"] = m.black_level_dn;
    j["saturation_dn"] = m.saturation_dn;
    j["saturation_guessed"] = guessed;
    j["linear"] = linear;
    j["knots"] = m.inverse_response.size();
    j["pixels_used"] = fit.pixels_used;
    j["samples_used"] = fit.samples_used;
    j["pixels_inconsistent"] = fit.pixels_inconsistent;
    j["pixels_rejected"] = fit.pixels_rejected;
    j["rms_log_residual"] = fit.rms_log_residual;
    j["max_abs_log_residual"] = fit.max_abs_log_residual;
    j["monotonic"] = fit.monotonic;
    j["knots_adjusted"] = fit.knots_adjusted;
    j["dn_range_with_data"] = {fit.dn_min_with_data, fit.dn_max_with_data};
    if (!linear) j["exposure_ratio"] = fit.exposure_ratio;
    j["scale"] = m.scale;
    j["scale_from_reference"] = has_lum;
    if (has_lum) {
      j["reference_pixel"] = {ref_u, ref_v};
      j["reference_luminance_cd_m2"] = reference_luminance;
      j["merged_luminance_unscaled"] = merged_luminance;
    }
    j["nd_transmittance"] = m.nd_transmittance;
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("bracket            %zu frames, %dx%dx%d\n", frames.size(), frames[0].image.width, frames[0].image.height,
              frames[0].image.channels);
  std::printf("levels             black %g DN, saturation %g DN%s\n", m.black_level_dn, m.saturation_dn,
              guessed ? " (guessed from the data's bit depth)" : "");
  if (linear)
    std::printf("response           linear (given); ");
  else
    std::printf("response           recovered (Debevec-Malik, log-DN knots), %zu-entry table; ", m.inverse_response.size());
  std::printf("fit over %zu elements, %zu samples\n", fit.pixels_used, fit.samples_used);
  std::printf("fit quality        rms log residual %.4f, max %.4f; %s%s\n", fit.rms_log_residual, fit.max_abs_log_residual,
              fit.monotonic ? "monotonic" : "NOT monotonic: ",
              fit.monotonic ? "" : (std::to_string(fit.knots_adjusted) + " knots raised").c_str());
  std::printf("data cover         DN %.1f..%.1f above black; %zu elements refused for motion, %zu as outliers\n",
              fit.dn_min_with_data, fit.dn_max_with_data, fit.pixels_inconsistent, fit.pixels_rejected);
  if (has_lum)
    std::printf("scale              %.9g cd/m^2 per unit (pixel %d,%d: %g -> %g cd/m^2)\n", m.scale, ref_u, ref_v,
                merged_luminance, reference_luminance);
  else
    std::printf("scale              1 (relative; give --reference-luminance and --reference-pixel for cd/m^2)\n");
  std::printf("wrote              %s\n", out.c_str());
  return 0;
}

// --- Field calibration fits: each updates --radiometry IN into --out OUT. ---------------------

// --flat-field: a directory (each subdirectory holding a bracket.csv is one view, in name order)
// or a comma-separated list of bracket CSVs.
std::vector<std::vector<BracketFrame>> read_views(const std::string& spec) {
  std::vector<std::string> csvs;
  namespace fs = std::filesystem;
  std::error_code ec;
  if (fs::is_directory(spec, ec)) {
    for (const auto& e : fs::directory_iterator(spec, ec))
      if (e.is_directory() && fs::is_regular_file(e.path() / "bracket.csv")) csvs.push_back((e.path() / "bracket.csv").string());
    std::sort(csvs.begin(), csvs.end());
    if (csvs.empty()) throw InvalidArgument("--flat-field " + spec + ": no subdirectory holds a bracket.csv");
  } else {
    std::size_t at = 0;
    while (at <= spec.size()) {
      const std::size_t comma = std::min(spec.find(',', at), spec.size());
      if (comma > at) csvs.push_back(spec.substr(at, comma - at));
      at = comma + 1;
    }
    if (csvs.empty()) throw UsageError("--flat-field takes a directory or CSV,CSV,...");
  }
  std::vector<std::vector<BracketFrame>> views;
  for (const auto& c : csvs) views.push_back(luminance::read_bracket_csv(c));
  return views;
}

nlohmann::ordered_json vector_json(const Eigen::Vector3d& v) { return {v[0], v[1], v[2]}; }

void fit_flat(const Args& args, RadiometricModel& m, nlohmann::ordered_json& j) {
  luminance::FlatFieldOptions o;
  if (auto c = args.value("vignetting-centre")) {
    const std::vector<double> xy = parse_number_list(*c, "--vignetting-centre");
    if (xy.size() != 2) throw UsageError("--vignetting-centre takes X,Y (pixels)");
    o.centre_px = {xy[0], xy[1]};
  }
  o.radius_px = args.number_or("vignetting-radius", 0, Range::non_negative());
  o.terms = args.int_or("vignetting-terms", o.terms, 1, 4);
  o.min_frames = args.int_or("min-frames", o.min_frames, 1, 1000);
  o.max_nonuniformity = args.number_or("max-nonuniformity", o.max_nonuniformity, Range{0, 1, false});
  o.per_channel = !args.flag("one-falloff");
  const auto views = read_views(args.required("flat-field"));
  const luminance::FlatFieldFit f = luminance::fit_flat_field(views, m, o);
  luminance::apply(f, m);
  j["fit"] = "flat-field";
  j["views"] = f.frames;
  j["pixels_used"] = f.pixels_used;
  j["centre_px"] = {f.vignetting.centre_px.x(), f.vignetting.centre_px.y()};
  j["radius_px"] = f.vignetting.radius_px;
  j["coefficients"] = f.vignetting.coefficients;
  j["channel_coefficients"] = {f.channel_coefficients[0], f.channel_coefficients[1], f.channel_coefficients[2]};
  j["channel_deviation"] = vector_json(f.channel_deviation);
  j["stored_per_channel"] = f.vignetting.per_channel();
  j["r_max"] = f.r_max;
  j["edge_falloff"] = f.edge_falloff;
  j["rms_residual"] = f.rms_residual;
  j["max_residual"] = f.max_residual;
  j["nonuniformity"] = f.nonuniformity;
  j["view_level"] = f.frame_level;
  if (args.flag("json")) return;
  std::printf("flat field         %zu views, %zu pixels; centre %.1f,%.1f px, radius %.1f px\n", f.frames, f.pixels_used,
              f.vignetting.centre_px.x(), f.vignetting.centre_px.y(), f.vignetting.radius_px);
  std::printf("falloff            v(r) = 1");
  for (std::size_t k = 0; k < f.vignetting.coefficients.size(); ++k)
    std::printf(" %+.5f r^%zu", f.vignetting.coefficients[k], 2 * (k + 1));
  std::printf("; v(r_max = %.3f) = %.4f\n", f.r_max, f.edge_falloff);
  std::printf("residuals          rings rms %.3f %%, max %.3f %%; azimuthal %.3f %%\n", 100 * f.rms_residual,
              100 * f.max_residual, 100 * f.nonuniformity);
  std::printf("per channel        R G B differ from the common falloff by at most %.3f %% %.3f %% %.3f %%\n",
              100 * f.channel_deviation[0], 100 * f.channel_deviation[1], 100 * f.channel_deviation[2]);
  if (f.vignetting.per_channel()) {
    const char* names[] = {"R", "G", "B"};
    for (int c = 0; c < 3; ++c) {
      const auto& k = f.vignetting.channel_coefficients[std::size_t(c)];
      double v_edge = 1, p = 1;
      for (double a : k) p *= f.r_max * f.r_max, v_edge += a * p;
      std::printf("  %s falloff        v(r) = 1", names[c]);
      for (std::size_t i = 0; i < k.size(); ++i) std::printf(" %+.5f r^%zu", k[i], 2 * (i + 1));
      std::printf("; v(r_max) = %.4f\n", v_edge);
    }
    std::printf("stored             each channel's falloff (colour frames; mono frames use the common one)\n");
  } else {
    std::printf("stored             the common falloff for every channel%s\n",
                args.flag("one-falloff") ? " (--one-falloff)" : " (mono views)");
  }
  double lo = 1, hi = 1;
  for (double l : f.frame_level) lo = std::min(lo, l), hi = std::max(hi, l);
  std::printf("source stability   view levels %.4f..%.4f of the first\n", lo, hi);
}

void fit_chart(const Args& args, RadiometricModel& m, nlohmann::ordered_json& j) {
  luminance::ChartOptions o;
  o.white_balance = args.flag("white-balance");
  o.inset = args.number_or("patch-inset", o.inset, Range{0, 0.5, false});
  const luminance::Chart chart = luminance::Chart::load(args.required("chart"));
  const auto frames = luminance::read_bracket_csv(args.required("bracket"));
  const luminance::ColourFit f = luminance::fit_colour_matrix(frames, chart, m, o);
  luminance::apply(f, m);
  j["fit"] = "chart";
  j["patches"] = f.patches.size();
  j["white_balanced"] = f.white_balanced;
  nlohmann::ordered_json M = nlohmann::ordered_json::array();
  for (int r = 0; r < 3; ++r) M.push_back({f.camera_to_rgb(r, 0), f.camera_to_rgb(r, 1), f.camera_to_rgb(r, 2)});
  j["camera_to_rgb"] = M;
  j["rms_delta_e"] = f.rms_delta_e;
  j["max_delta_e"] = f.max_delta_e;
  j["rms_rgb"] = f.rms_rgb;
  nlohmann::ordered_json ps = nlohmann::ordered_json::array();
  for (const auto& p : f.patches)
    ps.push_back({{"name", p.name}, {"pixels", p.pixels}, {"camera", vector_json(p.camera)}, {"fitted_rgb", vector_json(p.fitted)},
                  {"reference_rgb", vector_json(p.reference)}, {"delta_e", p.delta_e}});
  j["residuals"] = ps;
  if (args.flag("json")) return;
  std::printf("chart              %zu patches%s; dE*ab rms %.2f, max %.2f; linear RGB rms %.4f\n", f.patches.size(),
              f.white_balanced ? " (white balanced)" : "", f.rms_delta_e, f.max_delta_e, f.rms_rgb);
  for (int r = 0; r < 3; ++r)
    std::printf("camera_to_rgb      %+.5f %+.5f %+.5f\n", f.camera_to_rgb(r, 0), f.camera_to_rgb(r, 1), f.camera_to_rgb(r, 2));
  std::printf("%-18s %8s  %-26s %-26s %6s\n", "patch", "pixels", "fitted rgb", "reference rgb", "dE");
  for (const auto& p : f.patches)
    std::printf("%-18s %8zu  %.4f %.4f %.4f    %.4f %.4f %.4f    %6.2f\n", p.name.c_str(), p.pixels, p.fitted[0], p.fitted[1],
                p.fitted[2], p.reference[0], p.reference[1], p.reference[2], p.delta_e);
}

void fit_nd(const Args& args, RadiometricModel& m, nlohmann::ordered_json& j) {
  luminance::NdOptions o;
  o.max_spread = args.number_or("max-spread", o.max_spread, Range{0, 10, false});
  const auto with = luminance::read_bracket_csv(args.required("nd-with"));
  const auto without = luminance::read_bracket_csv(args.required("nd-without"));
  const luminance::NdFit f = luminance::fit_nd_filter(with, without, m, o);
  luminance::apply(f, m);
  j["fit"] = "nd";
  j["transmittance"] = vector_json(f.transmittance);
  j["nd_transmittance"] = f.mean_transmittance;
  j["nd_colour"] = vector_json(f.colour);
  j["optical_density"] = -std::log10(f.mean_transmittance);
  j["spread"] = vector_json(f.spread);
  j["pixels_valid"] = f.pixels_valid;
  j["pixels"] = f.pixels;
  j["with_clipped"] = f.with_clipped;
  j["with_dark"] = f.with_dark;
  j["without_clipped"] = f.without_clipped;
  j["without_dark"] = f.without_dark;
  if (args.flag("json")) return;
  std::printf("nd filter          transmits R %.6g G %.6g B %.6g (camera channels)\n", f.transmittance[0], f.transmittance[1],
              f.transmittance[2]);
  std::printf("model              nd_transmittance %.6g (OD %.3f), nd_colour %.4f %.4f %.4f\n", f.mean_transmittance,
              -std::log10(f.mean_transmittance), f.colour[0], f.colour[1], f.colour[2]);
  std::printf("residuals          per-pixel ratio spread R %.2f %% G %.2f %% B %.2f %% (noise + scene change)\n",
              100 * f.spread[0], 100 * f.spread[1], 100 * f.spread[2]);
  std::printf("overlap            %zu of %zu pixels valid in both (with: %zu clipped, %zu dark; without: %zu clipped, %zu dark)\n",
              f.pixels_valid, f.pixels, f.with_clipped, f.with_dark, f.without_clipped, f.without_dark);
}

void fit_luxmeter(const Args& args, RadiometricModel& m, nlohmann::ordered_json& j) {
  luminance::LuxmeterOptions o;
  o.max_factor = args.number_or("luxmeter-max-factor", o.max_factor, Range::non_negative());
  const double lux = args.number("luxmeter");
  const calib::CameraModel model = calib::CameraModel::load(args.required("model"));
  const Eigen::Matrix3d R_enu_cam = parse_rotation(args.required("R-enu-cam"));
  const luminance::Dome dome = luminance::Dome::from_spec(args.value("dome").value_or("geodesic:6"));
  const auto frames = luminance::read_bracket_csv(args.required("bracket"));
  luminance::SkyTableOptions to;
  to.cfa = luminance::cfa_from_string(m.cfa);
  const luminance::SkyTable table = luminance::SkyTable::build(model, R_enu_cam, dome, to);
  luminance::BracketMeasureOptions bo;
  bo.threads = args.threads_or("threads", 1);
  const luminance::SkyMeasurement sky = luminance::measure_sky_bracket(table, frames, m, bo);
  const luminance::LuxmeterFit f = luminance::fit_scale_to_luxmeter(sky, dome, m.scale, lux, o);
  luminance::apply(f, m);
  j["fit"] = "luxmeter";
  j["luxmeter_lux"] = f.luxmeter_lux;
  j["frames_lux"] = f.frames_lux;
  j["frames_sky_lux"] = f.frames_sky_lux;
  j["frames_sun_lux"] = f.frames_sun_lux;
  j["ratio"] = f.ratio;
  j["previous_scale"] = f.previous_scale;
  j["scale"] = f.scale;
  j["coverage"] = f.coverage;
  j["sun_visible"] = f.sun_visible;
  j["warnings"] = sky.warnings;
  for (const auto& w : sky.warnings) std::fprintf(stderr, "warning: %s\n", w.c_str());
  if (args.flag("json")) return;
  std::printf("luxmeter           %.6g lux; frames %.6g lux (sky %.6g + sun %.6g) with the present scale\n", f.luxmeter_lux,
              f.frames_lux, f.frames_sky_lux, f.frames_sun_lux);
  std::printf("scale              %.9g -> %.9g cd/m^2 per unit (frames / luxmeter = %.4f)\n", f.previous_scale, f.scale, f.ratio);
  std::printf("coverage           %.2f %% of the cosine-weighted upper hemisphere; sun %s\n", 100 * f.coverage,
              f.sun_visible ? "measured" : "not visible");
}

// The fit named by its option, or none (the response calibration).
const char* field_fit(const Args& args) {
  const char* found = nullptr;
  for (const char* k : {"flat-field", "chart", "nd-with", "luxmeter"})
    if (args.value(k)) {
      if (found) throw UsageError(std::string("--") + found + " and --" + k + " are separate fits: one per run");
      found = k;
    }
  return found;
}

int calibrate_field(const Args& args, const std::string& fit) {
  for (const char* only : {"black-level", "saturation", "reference-luminance", "reference-pixel", "nd", "knots", "lambda",
                           "read-noise", "gain-e-per-dn"})
    if (args.value(only)) throw UsageError(std::string("--") + only + " is for the response calibration, not --" + fit);
  if (args.flag("linear")) throw UsageError("--linear is for the response calibration, not --" + fit);
  if (fit == "nd-with" && !args.value("nd-without")) throw UsageError("--nd-with needs --nd-without");
  if (fit != "nd-with" && args.value("nd-without")) throw UsageError("--nd-without goes with --nd-with");
  const std::string in = args.required("radiometry"), out = args.required("out");
  RadiometricModel m = RadiometricModel::load(in);
  nlohmann::ordered_json j;
  j["in"] = in;
  j["out"] = out;
  if (fit == "flat-field") fit_flat(args, m, j);
  else if (fit == "chart") fit_chart(args, m, j);
  else if (fit == "nd-with") fit_nd(args, m, j);
  else fit_luxmeter(args, m, j);
  m.save(out);
  if (args.flag("json")) std::cout << json_text(j) << "\n";
  else std::printf("wrote              %s (from %s)\n", out.c_str(), in.c_str());
  return 0;
}

int merge(const Args& args) {
  const std::string out = args.required("out");
  const std::vector<BracketFrame> frames = luminance::read_bracket_csv(args.required("bracket"));
  RadiometricModel m;
  bool guessed = false;
  if (const auto path = args.value("radiometry")) {
    if (args.value("black-level") || args.value("saturation"))
      throw UsageError("--radiometry gives the levels; --black-level/--saturation are for merging without one");
    m = RadiometricModel::load(*path);
  } else {
    levels(args, frames, m, guessed);
  }
  const auto t0 = std::chrono::steady_clock::now();
  const luminance::MergeResult r = luminance::merge_bracket(frames, m);
  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  luminance::write_radiance_exr(out, r.radiance);
  double y_max = 0, y_sum = 0;
  for (int y = 0; y < r.radiance.height; ++y)
    for (int x = 0; x < r.radiance.width; ++x) {
      const double Y = luminance::luminance_of(r.radiance.pixel(x, y));
      y_max = std::max(y_max, Y);
      y_sum += Y;
    }
  const double y_mean = y_sum / static_cast<double>(r.radiance.pixel_count());
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["out"] = out;
    j["width"] = r.radiance.width;
    j["height"] = r.radiance.height;
    j["frames"] = frames.size();
    j["saturation_dn"] = m.saturation_dn;
    j["saturation_guessed"] = guessed;
    j["clipped_pixels"] = r.clipped_pixels;
    j["dark_pixels"] = r.dark_pixels;
    j["outliers_rejected"] = r.outliers_rejected;
    j["luminance_max"] = y_max;
    j["luminance_mean"] = y_mean;
    j["wall_s"] = wall_s;
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("merged             %zu frames, %dx%d, in %.1f ms\n", frames.size(), r.radiance.width, r.radiance.height,
              wall_s * 1e3);
  if (guessed) std::printf("levels             black %g DN, saturation %g DN (guessed)\n", m.black_level_dn, m.saturation_dn);
  std::printf("clipped pixels     %zu (lower bounds)\n", r.clipped_pixels);
  std::printf("dark pixels        %zu\n", r.dark_pixels);
  std::printf("outliers rejected  %zu samples\n", r.outliers_rejected);
  std::printf("luminance          max %.6g, mean %.6g\n", y_max, y_mean);
  std::printf("wrote              %s (32-bit float OpenEXR, RGB)\n", out.c_str());
  return 0;
}

}  // namespace

int run_radiometry(const Argv& argv) {
  const Args args(argv,
                  {"bracket", "black-level", "saturation", "reference-luminance", "reference-pixel", "nd", "out",
                   "radiometry", "knots", "lambda", "read-noise", "gain-e-per-dn",
                   // field fits
                   "flat-field", "vignetting-centre", "vignetting-radius", "vignetting-terms", "min-frames",
                   "max-nonuniformity", "chart", "patch-inset", "nd-with", "nd-without", "max-spread", "luxmeter",
                   "luxmeter-max-factor", "model", "R-enu-cam", "dome", "threads"},
                  {"json", "linear", "white-balance", "one-falloff"});
  const std::string sub = args.positional(0, "subcommand (calibrate or merge)");
  if (args.positionals().size() > 1) throw UsageError("unexpected argument '" + args.positionals()[1] + "'");
  const char* fit = field_fit(args);
  // Options that belong to one fit only.
  const std::pair<const char*, const char*> owner[] = {
      {"vignetting-centre", "flat-field"}, {"vignetting-radius", "flat-field"}, {"vignetting-terms", "flat-field"},
      {"min-frames", "flat-field"},        {"max-nonuniformity", "flat-field"}, {"one-falloff", "flat-field"},
      {"patch-inset", "chart"},
      {"white-balance", "chart"},          {"max-spread", "nd-with"},          {"luxmeter-max-factor", "luxmeter"},
      {"model", "luxmeter"},               {"R-enu-cam", "luxmeter"},          {"dome", "luxmeter"},
      {"threads", "luxmeter"}};
  for (const auto& [option, of] : owner)
    if ((args.value(option) || args.flag(option)) && !(fit && std::string(fit) == of))
      throw UsageError(std::string("--") + option + " is for calibrate --" + of);
  if (sub == "calibrate") {
    if (fit) return calibrate_field(args, fit);
    if (args.value("nd-without")) throw UsageError("--nd-without goes with --nd-with");
    return calibrate(args);
  }
  if (fit || args.value("nd-without")) throw UsageError("--flat-field, --chart, --nd-with and --luxmeter are for calibrate");
  if (sub == "merge") {
    for (const char* only : {"reference-luminance", "reference-pixel", "nd", "knots", "lambda", "read-noise", "gain-e-per-dn"})
      if (args.value(only)) throw UsageError(std::string("--") + only + " is for calibrate");
    if (args.flag("linear")) throw UsageError("--linear is for calibrate");
    return merge(args);
  }
  throw UsageError("unknown radiometry subcommand '" + sub + "' (calibrate or merge)");
}

}  // namespace skyshade::cli
