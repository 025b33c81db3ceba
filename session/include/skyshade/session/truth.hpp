#pragma once
// The truth a simulated recording carries (`skyshade session simulate`): per sky bracket S_i and
// the sun (truth.jsonl), per HMD frame its pose (hmd_truth.jsonl, also the format of an external
// pose stream). A missing file is no lines; ParseError names the file and line of a bad one.
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace skyshade::session {

struct TruthLine {
  std::vector<double> S;
  bool sun_visible = false;
  Eigen::Vector3d sun_dir = Eigen::Vector3d::UnitZ();
  double sun_lux = 0;
};

struct HmdTruth {
  Eigen::Isometry3d T_enu_hmd = Eigen::Isometry3d::Identity();
};

// By bracket_id.
std::map<std::uint64_t, TruthLine> read_truth(const std::string& path);
// By HMD frame sequence.
std::map<std::uint64_t, HmdTruth> read_hmd_truth(const std::string& path);

}  // namespace skyshade::session
