#pragma once
// One checked way to read an untrusted input file whole (docs/CONVENTIONS.md, "Input"): only a
// regular file, only up to a size cap, and never blocking. std::ifstream would read /dev/zero
// until memory runs out, block forever on a FIFO, throw std::ios_base::failure on a directory,
// and read a 2.5 GB file before anyone could say it is too large.
#include <sys/types.h>

#include <cstdint>
#include <string>
#include <vector>

namespace skyshade {

// Throws IoError unless path names (through symlinks) an existing regular file of at most
// max_bytes. `what` names the file's role in messages ("camera model", "image").
void require_regular_file(const std::string& path, const std::string& what, std::uint64_t max_bytes = UINT64_MAX);

// "a directory", "a FIFO", "a character device", ... for an st_mode that is not a regular file.
std::string file_type_name(mode_t mode);

// For writers that replace `path` (temp + rename): throws IoError when path exists and is not a
// regular file, which the rename would silently turn into one (/dev/full, a FIFO, a socket).
void refuse_to_replace_non_regular(const std::string& path, const std::string& what);

// The whole content of the regular file `path`, at most max_bytes. Throws IoError naming the
// path and the reason (missing, a directory/FIFO/device, too large, a read error).
template <typename Bytes = std::string>
Bytes read_regular_file(const std::string& path, std::uint64_t max_bytes, const std::string& what);

extern template std::string read_regular_file<std::string>(const std::string&, std::uint64_t, const std::string&);
extern template std::vector<std::uint8_t> read_regular_file<std::vector<std::uint8_t>>(const std::string&, std::uint64_t,
                                                                                       const std::string&);

}  // namespace skyshade
