#include "args.hpp"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <sstream>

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

double parse_number(const std::string& text, const std::string& what) {
  errno = 0;
  char* end = nullptr;
  const double v = std::strtod(text.c_str(), &end);
  if (text.empty() || end != text.c_str() + text.size() || errno == ERANGE || !std::isfinite(v))
    throw UsageError(what + ": not a finite number: '" + text + "'");
  return v;
}

std::vector<double> parse_number_list(const std::string& text, const std::string& what) {
  std::vector<double> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(parse_number(item, what));
  return out;
}

double Args::number(const std::string& name) const { return parse_number(required(name), "--" + name); }
double Args::number_or(const std::string& name, double fallback) const {
  const auto v = value(name);
  return v ? parse_number(*v, "--" + name) : fallback;
}

std::string Args::positional(std::size_t index, const std::string& what) const {
  if (index >= positionals_.size()) throw UsageError("missing " + what);
  return positionals_[index];
}

}  // namespace skyshade::cli
