#pragma once
// The one number parser for command-line options and text formats (issue 28). Decimal only,
// the whole text consumed: no leading or trailing blanks, no hexadecimal ("0x10"), no "inf" or
// "nan", no value out of range. Integers are exact: "6.5", "1e3" and 2^40 for an int are refused,
// never truncated or wrapped. Errors are ParseError naming `what` and the text.
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <string_view>
#include <type_traits>

#include "skyshade/error.hpp"

namespace skyshade::base {

// A finite decimal number: [+-]digits[.digits][(e|E)[+-]digits] (".5" and "5." too).
double parse_decimal(std::string_view text, const std::string& what);

// A decimal integer [+-]digits within [min, max].
std::int64_t parse_integer(std::string_view text, const std::string& what,
                           std::int64_t min = std::numeric_limits<std::int64_t>::min(),
                           std::int64_t max = std::numeric_limits<std::int64_t>::max());

// An unsigned decimal integer digits within [0, max] (for 64-bit seeds, counts, offsets).
std::uint64_t parse_unsigned(std::string_view text, const std::string& what,
                             std::uint64_t max = std::numeric_limits<std::uint64_t>::max());

// The text as it appears in messages: quoted, control bytes escaped, cut at 64 characters.
std::string quoted_for_message(std::string_view text);

// An integer from a JSON value (nlohmann's get<int>() truncates 6.5 to 6 and wraps 2^40):
// a JSON integer, or a number with no fraction, within [min, max]. Json is nlohmann's type,
// a template parameter so base does not include it.
template <typename Int, typename Json>
Int json_integer(const Json& j, const std::string& what, Int min = std::numeric_limits<Int>::min(),
                 Int max = std::numeric_limits<Int>::max()) {
  static_assert(std::is_integral_v<Int> && sizeof(Int) <= 8);
  const std::string range = " (must be a whole number in [" + std::to_string(min) + ", " + std::to_string(max) + "])";
  // Both bounds as long double hold every 64-bit integer exactly (x86's 64-bit mantissa).
  const auto in_range = [&](long double v) {
    return v >= static_cast<long double>(min) && v <= static_cast<long double>(max);
  };
  if (j.is_number_unsigned()) {
    const auto v = j.template get<std::uint64_t>();
    if (!in_range(static_cast<long double>(v))) throw ParseError(what + ": " + std::to_string(v) + " is out of range" + range);
    return static_cast<Int>(v);
  }
  if (j.is_number_integer()) {
    const auto v = j.template get<std::int64_t>();
    if (!in_range(static_cast<long double>(v))) throw ParseError(what + ": " + std::to_string(v) + " is out of range" + range);
    return static_cast<Int>(v);
  }
  if (j.is_number_float()) {
    const double v = j.template get<double>();
    if (!(v == std::floor(v)) || !in_range(static_cast<long double>(v)))
      throw ParseError(what + ": " + format_value(v) + " is not a whole number in range" + range);
    return static_cast<Int>(v);
  }
  throw ParseError(what + ": expected a number, got " + std::string(j.type_name()) + range);
}

}  // namespace skyshade::base
