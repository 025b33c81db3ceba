#include "skyshade/error.hpp"

#include <cstdio>

namespace skyshade {

std::string format_value(double value) {
  char buffer[40];
  std::snprintf(buffer, sizeof buffer, "%.17g", value);
  return buffer;
}

}  // namespace skyshade
