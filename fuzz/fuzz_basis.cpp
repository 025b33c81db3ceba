// Basis files (the baked shadow basis: header, sections, checksums, META), read from memory.
#include <vector>

#include "fuzz_support.hpp"
#include "skyshade/runtime/basis_store.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace skyshade;
  fuzz::expect_only_skyshade_errors([&] {
    const runtime::BasisStore store = runtime::BasisStore::from_bytes(std::vector<std::uint8_t>(data, data + size),
                                                                      "fuzz.basis");
    for (std::size_t j = 0; j < store.planes(); ++j) store.plane(j);
    store.model_enu();
    store.proxy_enu();
  });
  return 0;
}
