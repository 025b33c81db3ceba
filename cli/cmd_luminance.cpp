#include "args.hpp"
#include "commands.hpp"

namespace skyshade::cli {
int run_luminance(const Argv&) { throw UsageError("luminance: arrives with the luminance issue"); }
}  // namespace skyshade::cli
