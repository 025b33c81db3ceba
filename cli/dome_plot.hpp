#pragma once
// The dome plot lives in the session library (its report draws the sky); the CLI's other
// commands use it by these names.
#include "skyshade/session/dome_plot.hpp"

namespace skyshade::cli {
using session::azimuth_deg;
using session::DomePlot;
using session::elevation_deg;
using session::write_dome_svg;
}  // namespace skyshade::cli
