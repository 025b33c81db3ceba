#pragma once
// One checked way to write an output file whole (docs/CONVENTIONS.md, "Output"): the bytes go to
// `path + ".tmp"`, are flushed to disk, then renamed over `path`, so a crash, a full disk or a
// kill leaves the old file or the new one, never half of either. A path that exists and is not a
// regular file (a directory, /dev/full, a FIFO) is refused: the rename would silently replace it.
#include <cstdint>
#include <string>
#include <string_view>

namespace skyshade {

// Throws IoError naming `what` ("camera model", "basis store"), the path and the reason; the
// temporary is removed on failure.
void write_file_replacing(const std::string& path, std::string_view bytes, const std::string& what);

}  // namespace skyshade
