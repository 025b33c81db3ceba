#include "skyshade/luminance/radiometry.hpp"

namespace skyshade::luminance {}  // filled in by the radiometry work
