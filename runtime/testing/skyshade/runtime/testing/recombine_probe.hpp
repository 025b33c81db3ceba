#pragma once
// For benchmarks and tests only (bench_recombine --decompose): parts of a frame's work left out,
// so that the rest can be timed alone. Not part of the renderer's API: runtime/testing/ is on the
// include path of tests/ and bench/ only (they link skyshade::runtime_testing) and of recombine.cpp.
#include <cstdint>
#include <string>

#include "skyshade/runtime/recombine.hpp"

namespace skyshade::runtime {

// Left out on the planned tiles of the SIMD kernels' packed layout (the common case); other
// tiles run as usual. The images are then wrong.
enum class RecombineProbe : std::uint8_t {
  full,              // the frame as it is
  loads_only_sums,   // each streamed run read once with plain loads, no multiply-adds; then alpha and writes
  no_loads,          // no streamed run read (its sums taken as 0); constants, alpha and writes as usual
  loads_only,        // the runs read once; no alpha and no image writes
  bookkeeping_only,  // neither: the per-tile and per-strip work alone
};
std::string to_string(RecombineProbe p);

// The recombiner's later frames leave out what `probe` names. Throws InvalidArgument where the
// recombiner has no packed layout for it to act on (packed_layout off, the scalar kernel, a CPU
// without AVX2, or tiles that take the portable strips).
void set_recombine_probe(Recombiner& recombiner, RecombineProbe probe);

}  // namespace skyshade::runtime
