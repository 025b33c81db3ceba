#include "skyshade/base/parse_number.hpp"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <system_error>

#include "skyshade/error.hpp"

namespace skyshade::base {
namespace {

bool is_digit(char c) { return c >= '0' && c <= '9'; }

// Whether text has the decimal grammar above. std::from_chars alone would also take "inf",
// "nan" and hexadecimal floats in some formats, and refuses a leading '+'.
bool has_decimal_grammar(std::string_view t) {
  std::size_t i = 0;
  if (i < t.size() && (t[i] == '+' || t[i] == '-')) ++i;
  std::size_t digits = 0;
  while (i < t.size() && is_digit(t[i])) ++i, ++digits;
  if (i < t.size() && t[i] == '.') {
    ++i;
    while (i < t.size() && is_digit(t[i])) ++i, ++digits;
  }
  if (digits == 0) return false;
  if (i < t.size() && (t[i] == 'e' || t[i] == 'E')) {
    ++i;
    if (i < t.size() && (t[i] == '+' || t[i] == '-')) ++i;
    std::size_t exponent_digits = 0;
    while (i < t.size() && is_digit(t[i])) ++i, ++exponent_digits;
    if (exponent_digits == 0) return false;
  }
  return i == t.size();
}

bool has_integer_grammar(std::string_view t, bool allow_sign) {
  std::size_t i = 0;
  if (allow_sign && i < t.size() && (t[i] == '+' || t[i] == '-')) ++i;
  if (i == t.size()) return false;
  for (; i < t.size(); ++i)
    if (!is_digit(t[i])) return false;
  return true;
}

std::string_view without_plus(std::string_view t) {
  return !t.empty() && t.front() == '+' ? t.substr(1) : t;
}

[[noreturn]] void refuse(const std::string& what, std::string_view text, const std::string& why) {
  throw ParseError(what + ": " + quoted_for_message(text) + " " + why);
}

}  // namespace

std::string quoted_for_message(std::string_view text) {
  constexpr std::size_t kShown = 64;
  std::string out = "'";
  for (std::size_t i = 0; i < text.size() && i < kShown; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    if (c < 0x20 || c == 0x7f) {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      out += hex;
    } else {
      out += static_cast<char>(c);
    }
  }
  if (text.size() > kShown) out += "...(" + std::to_string(text.size()) + " characters)";
  return out + "'";
}

double parse_decimal(std::string_view text, const std::string& what) {
  if (!has_decimal_grammar(text)) refuse(what, text, "is not a decimal number");
  const std::string_view t = without_plus(text);
  double v = 0;
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  // from_chars reports underflow (1e-400) as out of range too: both are refused, since a value
  // that rounds to 0 or to a subnormal is never what a user typed on purpose.
  if (ec == std::errc::result_out_of_range || !std::isfinite(v))
    refuse(what, text, "is out of the range of a double");
  if (ec != std::errc() || end != t.data() + t.size()) refuse(what, text, "is not a decimal number");
  return v;
}

std::int64_t parse_integer(std::string_view text, const std::string& what, std::int64_t min,
                           std::int64_t max) {
  if (!has_integer_grammar(text, true)) refuse(what, text, "is not a whole decimal number");
  const std::string_view t = without_plus(text);
  std::int64_t v = 0;
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  if (ec == std::errc::result_out_of_range || (ec == std::errc() && (v < min || v > max)))
    refuse(what, text, "is out of range [" + std::to_string(min) + ", " + std::to_string(max) + "]");
  if (ec != std::errc() || end != t.data() + t.size()) refuse(what, text, "is not a whole decimal number");
  return v;
}

std::uint64_t parse_unsigned(std::string_view text, const std::string& what, std::uint64_t max) {
  if (!has_integer_grammar(text, false) && !(text.size() > 1 && text[0] == '+' && has_integer_grammar(text.substr(1), false)))
    refuse(what, text, "is not a whole non-negative decimal number");
  const std::string_view t = without_plus(text);
  std::uint64_t v = 0;
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  if (ec == std::errc::result_out_of_range || (ec == std::errc() && v > max))
    refuse(what, text, "is out of range [0, " + std::to_string(max) + "]");
  if (ec != std::errc() || end != t.data() + t.size()) refuse(what, text, "is not a whole decimal number");
  return v;
}

}  // namespace skyshade::base
