#include "args.hpp"
#include "commands.hpp"

namespace skyshade::cli {
int run_radiometry(const Argv&) { throw UsageError("radiometry: arrives with the luminance issue"); }
}  // namespace skyshade::cli
