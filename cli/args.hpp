#pragma once
// A small argument parser for the skyshade subcommands: --name VALUE, --flag, positionals.
#include <cstdint>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

namespace skyshade::cli {

// Bad command line: the CLI prints it with the subcommand's usage and exits 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// The values a numeric option may take, checked where it is parsed so that the message names the
// option (issue 28: negative --threads, --budget-ms -1 and --white-lux 0 were accepted).
struct Range {
  double min = -std::numeric_limits<double>::infinity();
  double max = std::numeric_limits<double>::infinity();
  bool min_exclusive = false;

  static Range positive() { return {0, std::numeric_limits<double>::infinity(), true}; }
  static Range non_negative() { return {0, std::numeric_limits<double>::infinity(), false}; }
  static Range between(double lo, double hi) { return {lo, hi, false}; }
  void check(double v, const std::string& what) const;
};

class Args {
 public:
  // value_options take a value; flags do not. Anything else starting with "--" is refused.
  Args(const std::vector<std::string>& argv, const std::set<std::string>& value_options,
       const std::set<std::string>& flags);

  bool flag(const std::string& name) const { return flags_.count(name) > 0; }
  std::optional<std::string> value(const std::string& name) const;
  std::string required(const std::string& name) const;
  // Decimal numbers only (no "0x10", no blanks, finite), within `range`.
  double number(const std::string& name, Range range = {}) const;  // required
  double number_or(const std::string& name, double fallback, Range range = {}) const;
  // Exact integers: "6.5", "1e3" and values outside [min, max] are refused, never truncated.
  std::int64_t integer(const std::string& name, std::int64_t min, std::int64_t max) const;  // required
  std::int64_t integer_or(const std::string& name, std::int64_t fallback, std::int64_t min,
                          std::int64_t max) const;
  int int_or(const std::string& name, int fallback, int min,
             int max = std::numeric_limits<int>::max()) const {
    return static_cast<int>(integer_or(name, fallback, min, max));
  }
  // A thread count: 0 = all cores, else 1..1024.
  int threads_or(const std::string& name, int fallback) const { return int_or(name, fallback, 0, 1024); }
  // Refuses positionals beyond the first `count` (issue 28: stray words were ignored).
  void allow_positionals(std::size_t count) const;
  const std::vector<std::string>& positionals() const { return positionals_; }
  std::string positional(std::size_t index, const std::string& what) const;

 private:
  std::map<std::string, std::string> values_;
  std::set<std::string> flags_;
  std::vector<std::string> positionals_;
};

// Decimal numbers as above, refused as a UsageError naming `what`.
double parse_number(const std::string& text, const std::string& what, Range range = {});
std::int64_t parse_integer(const std::string& text, const std::string& what, std::int64_t min,
                           std::int64_t max);
std::uint64_t parse_unsigned(const std::string& text, const std::string& what);  // seeds
std::vector<double> parse_number_list(const std::string& text, const std::string& what,
                                      Range range = {});

}  // namespace skyshade::cli
