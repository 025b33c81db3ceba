#pragma once
// The reference corners of AprilTag's own test images (../shared/external/apriltag-test-images,
// one tag a line: "id, (x y), (x y), (x y), (x y)", AprilTag 3.3 at decimate 1, no refine_edges,
// in AprilTag's pixel convention), read into the project's: (0,0) the centre of the first pixel,
// so every corner is shifted by -0.5 px. Shared by tests/ and bench/bench_refine.
#include <Eigen/Core>

#include <array>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace skyshade::test {

struct ReferenceTag {
  int id = -1;
  std::array<Eigen::Vector2d, 4> corners_px;  // AprilTag's corner order, the project's convention
};

inline std::vector<ReferenceTag> read_apriltag_reference(const std::string& path) {
  std::ifstream f(path);
  std::vector<ReferenceTag> out;
  std::string line;
  while (std::getline(f, line)) {
    for (char& ch : line)
      if (ch == ',' || ch == '(' || ch == ')') ch = ' ';
    std::istringstream s(line);
    ReferenceTag t;
    if (!(s >> t.id)) continue;
    for (auto& c : t.corners_px) {
      s >> c.x() >> c.y();
      c -= Eigen::Vector2d(0.5, 0.5);
    }
    out.push_back(t);
  }
  return out;
}

}  // namespace skyshade::test
