// skyshade radiometry calibrate | merge: the sky camera's radiometric model from a bracket, and
// brackets merged into calibrated float radiance (OpenEXR).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/image.hpp"
#include "skyshade/luminance/radiometry.hpp"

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
                   "radiometry", "knots", "lambda", "read-noise", "gain-e-per-dn"},
                  {"json", "linear"});
  const std::string sub = args.positional(0, "subcommand (calibrate or merge)");
  if (args.positionals().size() > 1) throw UsageError("unexpected argument '" + args.positionals()[1] + "'");
  if (sub == "calibrate") return calibrate(args);
  if (sub == "merge") {
    for (const char* only : {"reference-luminance", "reference-pixel", "nd", "knots", "lambda", "read-noise", "gain-e-per-dn"})
      if (args.value(only)) throw UsageError(std::string("--") + only + " is for calibrate");
    if (args.flag("linear")) throw UsageError("--linear is for calibrate");
    return merge(args);
  }
  throw UsageError("unknown radiometry subcommand '" + sub + "' (calibrate or merge)");
}

}  // namespace skyshade::cli
