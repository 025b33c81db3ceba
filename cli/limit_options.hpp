#pragma once
// The resource-limit options every command takes (docs/CONVENTIONS.md "Limits"): taken out of
// the arguments before the command parses its own, and set as the process's limits.
#include <string>

#include "args.hpp"
#include "commands.hpp"
#include "skyshade/base/resource_limits.hpp"

namespace skyshade::cli {

// Removes --max-file-mb, --max-image-pixels, --max-triangles, --max-texel-cells, --max-knots and
// --max-frames (as "--name V" or "--name=V") from argv and returns the limits they set over the
// defaults. Throws UsageError naming the option and the bad text.
ResourceLimits take_limit_options(Argv& argv);

// The option that raises a LimitExceeded's limit ("max_knots" -> "--max-knots"), or "".
std::string limit_option(const std::string& limit);

// The paragraph `skyshade help` prints about them.
extern const char* const kLimitOptionsHelp;

}  // namespace skyshade::cli
