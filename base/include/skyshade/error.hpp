#pragma once
// Error policy (docs/CONVENTIONS.md): library code throws these, never exits or aborts.
// Every message names the bad value. The CLI's main maps them to exit codes.
#include <stdexcept>
#include <string>
#include <utility>

namespace skyshade {

// Base of every skyshade error.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A caller-supplied value is out of range, non-finite or inconsistent.
class InvalidArgument : public Error {
 public:
  using Error::Error;
};

// A file or device could not be opened, read or written.
class IoError : public Error {
 public:
  using Error::Error;
};

// Input could be read but its content is malformed (garbled, truncated, unknown model).
class ParseError : public Error {
 public:
  using Error::Error;
};

// An input beyond one of the process's resource limits (base/resource_limits.hpp): legal in
// form, but larger than a real site needs (a 30000 x 30000 image, 400 x 300 knots). limit() is
// the ResourceLimits field; the command line names the --max-* option that raises it.
class LimitExceeded : public InvalidArgument {
 public:
  LimitExceeded(std::string limit, const std::string& message) : InvalidArgument(message), limit_(std::move(limit)) {}
  const std::string& limit() const noexcept { return limit_; }

 private:
  std::string limit_;
};

// Formats a double for error messages with full round-trip precision.
std::string format_value(double value);

}  // namespace skyshade
