// The recording's truth files (JSON lines).
#include "skyshade/session/truth.hpp"

#include <filesystem>
#include <nlohmann/json.hpp>
#include <sstream>

#include "skyshade/base/read_file.hpp"
#include "skyshade/error.hpp"

namespace skyshade::session {
namespace {

// Each non-empty line of a JSONL file to `fn`; a missing file is no lines. ParseError names the
// file and line of a bad one.
void for_each_json_line(const std::string& path, const std::function<void(const nlohmann::json&)>& fn) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return;
  std::istringstream in(read_regular_file(path, 1ull << 30, "JSON lines file"));
  std::string line;
  std::size_t number = 0;
  while (std::getline(in, line)) {
    ++number;
    if (line.empty()) continue;
    try {
      fn(nlohmann::json::parse(line));
    } catch (const nlohmann::json::exception& e) {
      throw ParseError(path + ":" + std::to_string(number) + ": " + e.what());
    }
  }
}

}  // namespace

std::map<std::uint64_t, TruthLine> read_truth(const std::string& path) {
  std::map<std::uint64_t, TruthLine> out;
  for_each_json_line(path, [&](const nlohmann::json& j) {
    TruthLine t;
    t.S = j.at("S").get<std::vector<double>>();
    t.sun_visible = j.at("sun").at("visible").get<bool>();
    const auto& d = j.at("sun").at("dir_enu");
    t.sun_dir = {d.at(0).get<double>(), d.at(1).get<double>(), d.at(2).get<double>()};
    t.sun_lux = j.at("sun").at("illuminance").get<double>();
    out[j.at("bracket_id").get<std::uint64_t>()] = t;
  });
  return out;
}

std::map<std::uint64_t, HmdTruth> read_hmd_truth(const std::string& path) {
  std::map<std::uint64_t, HmdTruth> out;
  for_each_json_line(path, [&](const nlohmann::json& j) {
    HmdTruth t;
    const auto& m = j.at("T_enu_hmd");
    Eigen::Matrix4d T;
    for (int k = 0; k < 16; ++k) T(k / 4, k % 4) = m.at(static_cast<std::size_t>(k)).get<double>();
    t.T_enu_hmd.matrix() = T;
    out[j.at("sequence").get<std::uint64_t>()] = t;
  });
  return out;
}

}  // namespace skyshade::session
