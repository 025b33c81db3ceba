#pragma once
// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), the checksum of recorded frames and index
// lines (docs/CAPTURE.md). Uses the SSE4.2 crc32 instruction when the CPU has it, else
// slicing-by-8 tables; both give the same value. crc32c("123456789") == 0xE3069283.
#include <cstddef>
#include <cstdint>
#include <string_view>

namespace skyshade::capture {

// Continues a running CRC: crc32c(b, crc32c(a)) == crc32c(a + b). Start with 0.
std::uint32_t crc32c(const void* data, std::size_t size, std::uint32_t crc = 0);
inline std::uint32_t crc32c(std::string_view text, std::uint32_t crc = 0) {
  return crc32c(text.data(), text.size(), crc);
}
// The portable table path, for tests that compare it with the hardware path.
std::uint32_t crc32c_portable(const void* data, std::size_t size, std::uint32_t crc = 0);

}  // namespace skyshade::capture
