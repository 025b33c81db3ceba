#include "skyshade/calib/time.hpp"

#include <cctype>
#include <cmath>
#include <cstdio>

#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

constexpr double kJulianDayUnixEpoch = 2440587.5;

bool is_leap(int year) { return (year % 4 == 0 && year % 100 != 0) || year % 400 == 0; }

class Cursor {
 public:
  Cursor(std::string_view text) : text_(text) {}
  bool done() const { return pos_ >= text_.size(); }
  char peek() const { return done() ? '\0' : text_[pos_]; }
  bool accept(char c) {
    if (peek() != c) return false;
    ++pos_;
    return true;
  }
  void expect(char c, const char* what) {
    if (!accept(c)) fail(std::string("expected '") + c + "' " + what);
  }
  // Reads exactly n digits (or at least n when at_least).
  int digits(std::size_t n, const char* what, bool at_least = false) {
    const std::size_t start = pos_;
    while (!done() && std::isdigit(static_cast<unsigned char>(peek())) &&
           (at_least || pos_ - start < n))
      ++pos_;
    if (pos_ - start < n || pos_ - start > 9) fail(std::string("bad ") + what);
    int value = 0;
    for (std::size_t i = start; i < pos_; ++i) value = value * 10 + (text_[i] - '0');
    return value;
  }
  double fraction() {
    double scale = 0.1, value = 0;
    const std::size_t start = pos_;
    while (!done() && std::isdigit(static_cast<unsigned char>(peek()))) {
      value += (text_[pos_++] - '0') * scale;
      scale /= 10;
    }
    if (pos_ == start) fail("expected digits after the decimal point");
    return value;
  }
  [[noreturn]] void fail(const std::string& why) const {
    throw InvalidArgument("bad ISO 8601 time '" + std::string(text_) + "' at character " +
                          std::to_string(pos_ + 1) + ": " + why +
                          " (expected e.g. 2003-10-17T12:30:30-07:00)");
  }

 private:
  std::string_view text_;
  std::size_t pos_ = 0;
};

}  // namespace

int days_in_month(int year, int month) {
  static constexpr int kDays[12] = {31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31};
  if (month < 1 || month > 12) throw InvalidArgument("month out of range: " + std::to_string(month));
  return month == 2 && is_leap(year) ? 29 : kDays[month - 1];
}

void CivilTime::validate() const {
  auto bad = [this](const std::string& field, const std::string& value) {
    throw InvalidArgument("invalid time " + format_iso8601(*this) + ": " + field + " " + value +
                          " out of range");
  };
  if (month < 1 || month > 12) bad("month", std::to_string(month));
  if (day < 1 || day > days_in_month(year, month)) bad("day", std::to_string(day));
  if (hour < 0 || hour > 24) bad("hour", std::to_string(hour));
  if (minute < 0 || minute > 59) bad("minute", std::to_string(minute));
  if (!(second >= 0 && second < 61)) bad("second", format_value(second));
  if (hour == 24 && (minute != 0 || second != 0)) bad("hour", "24 (only 24:00:00 is allowed)");
  if (utc_offset_min < -18 * 60 || utc_offset_min > 18 * 60)
    bad("UTC offset (minutes)", std::to_string(utc_offset_min));
}

CivilTime parse_iso8601(std::string_view text) {
  Cursor in(text);
  CivilTime t;
  int sign = 1;
  bool expanded = false;
  if (in.accept('-')) sign = -1, expanded = true;
  else if (in.accept('+')) expanded = true;
  t.year = sign * in.digits(4, "year (4 digits, or a sign and 4 or more)", expanded);
  in.expect('-', "after the year");
  t.month = in.digits(2, "month");
  in.expect('-', "after the month");
  t.day = in.digits(2, "day");
  if (!in.accept('T') && !in.accept(' ') && !in.accept('t')) in.fail("expected 'T' before the time");
  t.hour = in.digits(2, "hour");
  in.expect(':', "after the hour");
  t.minute = in.digits(2, "minute");
  if (in.accept(':')) {
    t.second = in.digits(2, "second");
    if (in.accept('.') || in.accept(',')) t.second += in.fraction();
  }
  if (in.accept('Z') || in.accept('z')) {
    t.utc_offset_min = 0;
  } else if (in.peek() == '+' || in.peek() == '-') {
    int offset_sign = 1;
    if (in.accept('-')) offset_sign = -1;
    else in.accept('+');
    const int hours = in.digits(2, "offset hours");
    int minutes = 0;
    if (in.accept(':')) minutes = in.digits(2, "offset minutes");
    else if (!in.done()) minutes = in.digits(2, "offset minutes");
    if (minutes > 59) in.fail("offset minutes out of range");
    t.utc_offset_min = offset_sign * (hours * 60 + minutes);
  } else if (in.done()) {
    in.fail("missing UTC offset: add Z or +HH:MM (a time without one is ambiguous)");
  } else {
    in.fail("unexpected character");
  }
  if (!in.done()) in.fail("trailing characters");
  t.validate();
  return t;
}

std::string format_iso8601(const CivilTime& t) {
  char buffer[96];
  const int offset = t.utc_offset_min < 0 ? -t.utc_offset_min : t.utc_offset_min;
  char year[16];
  if (t.year >= 0 && t.year <= 9999) std::snprintf(year, sizeof year, "%04d", t.year);
  else std::snprintf(year, sizeof year, "%+05d", t.year);
  std::snprintf(buffer, sizeof buffer, "%s-%02d-%02dT%02d:%02d:%09.6f%c%02d:%02d", year, t.month,
                t.day, t.hour, t.minute, t.second, t.utc_offset_min < 0 ? '-' : '+', offset / 60,
                offset % 60);
  return buffer;
}

// Howard Hinnant's days_from_civil, valid for the whole proleptic Gregorian range we use.
std::int64_t days_from_civil(int year, int month, int day) {
  const std::int64_t y = static_cast<std::int64_t>(year) - (month <= 2 ? 1 : 0);
  const std::int64_t era = (y >= 0 ? y : y - 399) / 400;
  const std::int64_t yoe = y - era * 400;
  const std::int64_t mp = (month + 9) % 12;
  const std::int64_t doy = (153 * mp + 2) / 5 + day - 1;
  const std::int64_t doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  return era * 146097 + doe - 719468;
}

double julian_day_ut(const CivilTime& t) {
  t.validate();
  const double seconds_of_day =
      t.hour * 3600.0 + t.minute * 60.0 + t.second - t.utc_offset_min * 60.0;
  return kJulianDayUnixEpoch + static_cast<double>(days_from_civil(t.year, t.month, t.day)) +
         seconds_of_day / 86400.0;
}

double julian_day_from_unix_ns(std::int64_t unix_ns) {
  // Split to keep precision: whole days exactly, the rest in seconds.
  const std::int64_t ns_per_day = 86400LL * 1000000000LL;
  std::int64_t days = unix_ns / ns_per_day;
  std::int64_t rest = unix_ns % ns_per_day;
  if (rest < 0) rest += ns_per_day, --days;
  return kJulianDayUnixEpoch + static_cast<double>(days) + static_cast<double>(rest) * 1e-9 / 86400.0;
}

double decimal_year_from_julian_day(double julian_day) {
  return 2000.0 + (julian_day - 2451544.5) / 365.2425;
}

}  // namespace skyshade::calib
