#pragma once
// Error policy (docs/CONVENTIONS.md): library code throws these, never exits or aborts.
// Every message names the bad value. The CLI's main maps them to exit codes.
#include <stdexcept>
#include <string>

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

// Formats a double for error messages with full round-trip precision.
std::string format_value(double value);

}  // namespace skyshade
