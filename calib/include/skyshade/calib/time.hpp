#pragma once
// Civil time for the sun: ISO 8601 parsing and Julian days.
// Two time representations exist (docs/CONVENTIONS.md): int64 ns since the Unix epoch (UTC,
// CLOCK_REALTIME) for recorded frames, and Julian days (UT) for astronomy, whose years
// -2000..6000 overflow int64 ns. Calendar dates are proleptic Gregorian (as ISO 8601 says),
// year 0 = 1 BC.
#include <cstdint>
#include <string>
#include <string_view>

namespace skyshade::calib {

struct CivilTime {
  int year = 1970;     // astronomical numbering: 0 = 1 BC, -1 = 2 BC
  int month = 1;       // 1..12
  int day = 1;         // 1..days in month
  int hour = 0;        // 0..24 (24 only as 24:00:00)
  int minute = 0;      // 0..59
  double second = 0;   // [0, 61) (60.x in a leap second)
  int utc_offset_min = 0;  // local time minus UTC, minutes, |offset| <= 18 h

  // Throws InvalidArgument naming the first bad field.
  void validate() const;
};

// Parses "YYYY-MM-DDTHH:MM[:SS[.fff]](Z|+HH:MM|-HH:MM|+HHMM|+HH)". A space may replace the T.
// Years outside 0000..9999 take a sign and may have more digits ("-1999-03-01T...").
// An offset is required: a time without one is ambiguous and refused.
CivilTime parse_iso8601(std::string_view text);

// Formats as ISO 8601 with the time's own offset, e.g. "2003-10-17T12:30:30-07:00".
std::string format_iso8601(const CivilTime& time);

int days_in_month(int year, int month);
// Days from 1970-01-01 to the given proleptic Gregorian date (negative before).
std::int64_t days_from_civil(int year, int month, int day);

// Julian day in UT of a validated civil time.
double julian_day_ut(const CivilTime& time);
// Julian day in UT of a Unix time in nanoseconds (UTC, leap seconds not counted, as POSIX).
double julian_day_from_unix_ns(std::int64_t unix_ns);
// Fractional Gregorian year of a Julian day (for Delta-T estimates).
double decimal_year_from_julian_day(double julian_day);

}  // namespace skyshade::calib
