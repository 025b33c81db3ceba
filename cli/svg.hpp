#pragma once
// The SVG writer and the plots' binning live in the session library (its report draws them);
// the CLI's other commands use them by these names.
#include "skyshade/session/svg.hpp"

namespace skyshade::cli {
using session::kPlotMaxBins;
using session::plot_bins;
using session::Svg;
}  // namespace skyshade::cli
