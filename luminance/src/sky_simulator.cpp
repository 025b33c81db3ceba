#include "skyshade/luminance/sky_simulator.hpp"

namespace skyshade::luminance {}  // filled in by the sky_simulator work
