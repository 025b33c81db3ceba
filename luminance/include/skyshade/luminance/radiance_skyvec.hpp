#pragma once
// The measured sky as a Radiance sky vector (docs/LUMINANCE.md "Radiance sky vectors"): the text
// matrix genskyvec writes and dctimestep reads, on the Tregenza / Reinhart patches of a Radiance
// dome ("tregenza", "reinhart:MF", dome.hpp), written and read here next to the Sky value.
//
// Rows: Radiance's bin 0 (the ground), then its sky patches in its order (dome cell i = row
// i + 1). Each row is the mean radiance over the patch in Radiance's units, as genskyvec's: W/sr/m^2
// in Radiance's RGB (primaries 0.640 0.330, 0.290 0.600, 0.150 0.060, white 1/3 1/3; 179 lm/W),
// converted colorimetrically from skyshade's Rec. 709 cd/m^2 (the same CIE XYZ, so the same
// luminance: Radiance's 179 (0.265 R + 0.670 G + 0.065 B) is skyshade's Y).
#include <optional>
#include <string>

#include <Eigen/Core>

#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/sky.hpp"

namespace skyshade::luminance {

// Where the sun goes. kSeparate (the default): out of the patches, given in the header
// (SKYSHADE_SUN=separate, its direction, radiance and solid angle) and, on request, as a
// Radiance `light`/`source` description of its own (format_radiance_sun). kInPatches: as
// genskyvec does, its energy added to the 3 patches whose centres are nearest the sun (within
// 30 deg), shared in proportion to 1 / (angle_rad + 0.02) (genskyvec.pl, rev. 2.3).
enum class RadianceSunMode { kSeparate, kInPatches };

struct RadianceSkyvecOptions {
  RadianceSunMode sun = RadianceSunMode::kSeparate;
  // The ground row (bin 0): ground_reflectance * horizontal illuminance (sky + sun) / pi, grey,
  // as gensky's ground glow and gendaymtx -g (default 0.2); or ground_radiance_rgb (Rec. 709
  // cd/m^2) when given. The camera's own below-horizon pixels are not used (they see the rig
  // and the roof it stands on, not the ground the building sees).
  double ground_reflectance = 0.2;
  std::optional<Eigen::Vector3d> ground_radiance_rgb;
  // The solid angle the separate sun's radiance is given over: a disc of this diameter (Radiance's
  // solar `source`, 0.533 deg as gensky's).
  double sun_diameter_deg = 0.533;
  // Informational header line (e.g. the command that made the file); one line, no newlines.
  std::string provenance;
  void validate() const;  // InvalidArgument naming the field
};

// Rec. 709 linear (cd/m^2 per channel) <-> Radiance RGB radiance (W/sr/m^2), through CIE XYZ.
Eigen::Vector3d radiance_rgb_from_rec709(const Eigen::Vector3d& rec709_cd_m2);
Eigen::Vector3d rec709_from_radiance_rgb(const Eigen::Vector3d& radiance_rgb);

// The sky vector's text (NROWS = cells + 1, NCOLS = 1, NCOMP = 3, FORMAT = ascii). The sky's
// dome spec must be a Radiance dome with the sky's cell count (InvalidArgument otherwise, saying
// which domes are). Patches the camera saw none of (coverage 0) are 0 and counted in the header.
std::string format_radiance_skyvec(const Sky& sky, const RadianceSkyvecOptions& options = {});
void write_radiance_skyvec(const std::string& path, const Sky& sky, const RadianceSkyvecOptions& options = {});  // + IoError

// The separate sun as a Radiance scene description (a `light` of the sun's radiance and a
// `source` of options.sun_diameter_deg at its direction), or InvalidArgument when it is not
// visible.
std::string format_radiance_sun(const Sky& sky, const RadianceSkyvecOptions& options = {});

// Strict reader of such a sky vector, skyshade's or genskyvec's. The header must start with
// "#?RADIANCE" and give NROWS (144 MF^2 + 2 for reinhart:MF, 146 for tregenza; or what
// SKYSHADE_DOME says), NCOLS=1 (one sky: a matrix of many time steps is refused), NCOMP=3,
// FORMAT=ascii; then exactly NROWS x 3 finite, non-negative numbers. The sky's cells are the
// patches (S_rgb = mean radiance x solid angle, in Rec. 709 lux); the ground row is checked and
// dropped (the dome has no ground). The sun: visible when SKYSHADE_SUN=separate gives it
// (direction, radiance, solid angle), else none (genskyvec's sun is in its patches). SH9 is
// projected from the cells (sh9_projected). ParseError / InvalidArgument naming `name`, the
// header key or the row.
Sky parse_radiance_skyvec(const std::string& text, const std::string& name);
Sky read_radiance_skyvec(const std::string& path);  // + IoError; files over 64 MiB refused

}  // namespace skyshade::luminance
