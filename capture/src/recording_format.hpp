#pragma once
// Private: the index line and frame file encodings of the recording format (docs/CAPTURE.md).
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "skyshade/capture/recording.hpp"

namespace skyshade::capture::detail {

// The header line of data.csv (without its newline).
extern const char* const kIndexHeader;
inline constexpr std::size_t kIndexFields = 19;

// One index line, with its trailing line checksum and newline.
std::string format_index_line(const std::string& file, const Frame& meta, std::uint64_t bytes,
                              std::uint32_t crc);
// Parses a line (without newline). nullopt + why when malformed, failing its checksum or holding
// values no recorder writes (non-finite or negative exposures, bits per sample outside 1..16 or
// wider than the pixel format, negative times, t_ns that is neither clock). *torn (optional) is
// true when the line fails as a cut or garbled write would (no checksum, checksum mismatch): only
// such a line may be a torn tail; a line whose checksum holds but whose values do not is damage.
std::optional<IndexEntry> parse_index_line(const std::string& line, std::string& why, bool* torn = nullptr);

// Why the values of an index entry are impossible, or empty when they are plausible.
std::string invalid_index_values(const IndexEntry& entry, std::int64_t t_ns);

// The file extension a frame is stored under: "png", "jpg" or "bin".
std::string frame_extension(const Frame& frame);
// Encodes a frame's bytes for its file. Throws InvalidArgument for impossible inputs.
std::vector<std::uint8_t> encode_frame_file(const Frame& frame, int png_compression);
// Decodes a frame file into pixel bytes for `meta`. false + why when it cannot.
bool decode_frame_file(const std::vector<std::uint8_t>& file, const std::string& extension,
                       const Frame& meta, std::vector<std::uint8_t>& data, std::string& why);

// Expected uncompressed size (0 for MJPEG).
std::size_t expected_bytes(const Frame& frame);

}  // namespace skyshade::capture::detail
