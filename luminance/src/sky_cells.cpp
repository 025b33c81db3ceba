#include "skyshade/luminance/sky_cells.hpp"

namespace skyshade::luminance {}
