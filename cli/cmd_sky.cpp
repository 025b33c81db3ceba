#include "args.hpp"
#include "commands.hpp"

namespace skyshade::cli {
int run_sky(const Argv&) { throw UsageError("sky: arrives with the luminance issue"); }
}  // namespace skyshade::cli
