#include "args.hpp"

#include <cmath>
#include <sstream>

#include "skyshade/base/parse_number.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {

Args::Args(const std::vector<std::string>& argv, const std::set<std::string>& value_options,
           const std::set<std::string>& flags) {
  for (std::size_t i = 0; i < argv.size(); ++i) {
    const std::string& a = argv[i];
    if (a.size() > 2 && a.rfind("--", 0) == 0) {
      std::string name = a.substr(2), inline_value;
      const bool has_inline = name.find('=') != std::string::npos;
      if (has_inline) inline_value = name.substr(name.find('=') + 1), name = name.substr(0, name.find('='));
      if (value_options.count(name)) {
        if (has_inline) values_[name] = inline_value;
        else if (i + 1 < argv.size()) values_[name] = argv[++i];
        else throw UsageError("option --" + name + " needs a value");
      } else if (flags.count(name) && !has_inline) {
        flags_.insert(name);
      } else {
        throw UsageError("unknown option --" + name);
      }
    } else {
      positionals_.push_back(a);
    }
  }
}

std::optional<std::string> Args::value(const std::string& name) const {
  const auto it = values_.find(name);
  if (it == values_.end()) return std::nullopt;
  return it->second;
}

std::string Args::required(const std::string& name) const {
  const auto v = value(name);
  if (!v) throw UsageError("missing required option --" + name);
  return *v;
}

void Range::check(double v, const std::string& what) const {
  const bool low = min_exclusive ? !(v > min) : !(v >= min);
  if (!low && !(v > max)) return;
  std::string allowed;
  if (std::isinf(max)) allowed = min_exclusive ? "> " + format_value(min) : ">= " + format_value(min);
  else allowed = "in [" + format_value(min) + ", " + format_value(max) + "]";
  throw UsageError(what + ": " + format_value(v) + " is out of range (must be " + allowed + ")");
}

double parse_number(const std::string& text, const std::string& what, Range range) {
  double v = 0;
  try {
    v = base::parse_decimal(text, what);
  } catch (const ParseError& e) {
    throw UsageError(e.what());
  }
  range.check(v, what);
  return v;
}

std::int64_t parse_integer(const std::string& text, const std::string& what, std::int64_t min,
                           std::int64_t max) {
  try {
    return base::parse_integer(text, what, min, max);
  } catch (const ParseError& e) {
    throw UsageError(e.what());
  }
}

std::uint64_t parse_unsigned(const std::string& text, const std::string& what) {
  try {
    return base::parse_unsigned(text, what);
  } catch (const ParseError& e) {
    throw UsageError(e.what());
  }
}

std::vector<double> parse_number_list(const std::string& text, const std::string& what, Range range) {
  std::vector<double> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(parse_number(item, what, range));
  if (out.empty() || text.back() == ',') throw UsageError(what + ": '" + text + "' is not a comma-separated list of numbers");
  return out;
}

double Args::number(const std::string& name, Range range) const {
  return parse_number(required(name), "--" + name, range);
}
double Args::number_or(const std::string& name, double fallback, Range range) const {
  const auto v = value(name);
  return v ? parse_number(*v, "--" + name, range) : fallback;
}
std::int64_t Args::integer(const std::string& name, std::int64_t min, std::int64_t max) const {
  return parse_integer(required(name), "--" + name, min, max);
}
std::int64_t Args::integer_or(const std::string& name, std::int64_t fallback, std::int64_t min,
                              std::int64_t max) const {
  const auto v = value(name);
  return v ? parse_integer(*v, "--" + name, min, max) : fallback;
}

void Args::allow_positionals(std::size_t count) const {
  if (positionals_.size() > count)
    throw UsageError("unexpected argument '" + positionals_[count] + "'");
}

std::string Args::positional(std::size_t index, const std::string& what) const {
  if (index >= positionals_.size()) throw UsageError("missing " + what);
  return positionals_[index];
}

}  // namespace skyshade::cli
