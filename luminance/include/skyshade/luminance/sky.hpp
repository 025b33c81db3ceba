#pragma once
// The measured sky as luminance hands it on: one value (Sky), its JSON ("skyshade-sky", docs/
// LUMINANCE.md "Output") written and read here, next to measure_sky. Runtime reads it (its
// SkyFrame is a view of it for recombination, SkyLighting one for shading); the CLI writes it.
//
// The contract: per cell of the dome, its direction, solid angle and S_rgb (finite, >= 0);
// the sun as its own light (visible, direction, direct normal illuminance); SH9 of the sky
// without the sun. JSON format_version 1 is what skyshade luminance has written since the
// format began; files without the optional members (cells, S, coverage, sh9, horizontal
// illuminances) are read as said at each member.
#include <array>
#include <cstddef>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/sh9.hpp"
#include "skyshade/luminance/sky_cells.hpp"

namespace skyshade::luminance {

inline constexpr const char* kSkyFormat = "skyshade-sky";
inline constexpr int kSkyFormatVersion = 1;  // the newest version written and read

// The sun as its own light (it is in no S_i).
struct SkySun {
  bool visible = false;
  Eigen::Vector3d dir_enu = Eigen::Vector3d::UnitZ();  // unit when visible; (0, 0, 1) when not
  double illuminance_lux = 0;  // direct normal illuminance, the same in R, G, B (no sun colour)
  bool clipped = false;        // some disc pixel was clipped in every exposure
  bool estimated = false;      // illuminance from a clear-sky model, not measured
  // Informational (the measurement's own; absent in hand-made files):
  std::optional<Eigen::Vector2d> centroid_px;  // imager pixels, when visible
  double exclusion_radius_deg = 0;
  std::size_t pixels = 0;                      // image pixels taken out as sun
  bool operator==(const SkySun&) const = default;
};

struct Sky {
  std::string dome_spec;                       // Dome::from_spec's text, e.g. "geodesic:8"
  std::vector<Eigen::Vector3d> cell_dir_enu;   // per cell, unit
  std::vector<double> cell_solid_angle_sr;     // per cell, finite, >= 0
  std::vector<Eigen::Vector3d> S_rgb;          // per cell, lux per channel, finite, >= 0
  std::vector<double> S;                       // per cell, luminance of S_rgb (Rec. 709), >= 0
  std::vector<double> coverage;                // per cell, seen fraction (>= 0, a hair above 1
                                               // where pixel footprints overshoot); empty: unknown
  SkySun sun;
  Sh9Rgb sh9 = zero_sh9();                     // of the sky without the sun, RGB (sh9.hpp)
  // True when sh9 was not measured but projected from the cells as point lights (a file without
  // "sh9"); then it is not written back either.
  bool sh9_projected = false;
  std::optional<double> horizontal_illuminance_lux;      // sky + sun, lux
  std::optional<double> horizontal_illuminance_sky_lux;  // sky alone, lux

  std::size_t cells() const { return S_rgb.size(); }
  // InvalidArgument naming the field: lengths that differ, non-finite or negative values,
  // non-unit directions, negative coverage, an empty dome spec.
  void validate() const;
  bool operator==(const Sky&) const = default;
};

// The measurement of one frame as the sky value: cells from the dome the table was built on,
// S_rgb with noise a hair below zero set to 0 (non-finite S is refused with InvalidArgument) and
// S its luminance, the sun's direction normalised and its illuminance at least 0.
Sky sky_of(const SkyMeasurement& m, const Dome& dome);

// skyshade-sky JSON, format_version 1 (docs/LUMINANCE.md "Output"), indented by 1. validate()s
// first. extra_members_json: a JSON object (text; empty = none) of informational members the
// format does not define (timings, the SPA check, ...), merged in after the contract's members:
// objects merge member by member (extra {"sun": {"spa": ...}} adds sun.spa); replacing one of the
// contract's members is refused (InvalidArgument).
std::string format_sky_json(const Sky& sky, const std::string& extra_members_json = {});
void write_sky_json(const std::string& path, const Sky& sky, const std::string& extra_members_json = {});  // + IoError

// Strict reader. Required: "format" = "skyshade-sky", "format_version" an integer from 1 to
// kSkyFormatVersion (newer is refused, saying which versions are read), "dome", "S_rgb" (n x 3
// numbers), "sun" with boolean "visible" (when true, "dir_enu" [3] and "illuminance"). Optional:
// "cells" (n objects of "dir_enu" and "solid_angle_sr"; else from the dome spec), "S" (n; else
// the luminance of S_rgb), "coverage" (n; else empty), "sh9" (9 x 3; else projected from the
// cells, sh9_projected), the sun's "clipped", "estimated", "centroid_px", "exclusion_radius_deg",
// "pixels", "horizontal_illuminance_lux", "horizontal_illuminance_sky_lux". Other members are
// ignored. ParseError (not JSON, a member missing or of the wrong type, lengths that differ),
// InvalidArgument (what Sky::validate refuses, a dome spec that is not one); every message starts
// with `name` and names the field.
Sky parse_sky_json(const std::string& json_text, const std::string& name);
Sky read_sky_json(const std::string& path);  // + IoError

}  // namespace skyshade::luminance
