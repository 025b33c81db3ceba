#pragma once
// The ASan + UBSan suite runs every case of the -Werror suite; a few long ones run there at a
// reduced size where the full size adds no coverage (fewer frames of the same walk, the same
// code paths): docs/CI.md "Reduced under the sanitizers" lists them and why.
namespace skyshade::test {
#if defined(__SANITIZE_ADDRESS__)
inline constexpr bool kUnderSanitizer = true;
#else
inline constexpr bool kUnderSanitizer = false;
#endif
}  // namespace skyshade::test
