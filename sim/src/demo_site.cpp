// The demo site (sim/demo_site.hpp): moved here unchanged from cli/cmd_session_simulate.cpp.
#include "skyshade/sim/demo_site.hpp"

#include <cmath>

namespace skyshade::sim {

DemoSite demo_site() {
  DemoSite s;
  const double yaw = 15 * M_PI / 180;  // the pagoda turned 15 deg anticlockwise from the axes
  s.T_enu_model.block<3, 3>(0, 0) << std::cos(yaw), -std::sin(yaw), 0, std::sin(yaw), std::cos(yaw), 0, 0, 0, 1;
  // Ground: 32 m east-west from the wall's face, 50 m north-south, 0.25 m texels.
  s.ground.name = "ground";
  s.ground.origin_enu = {-16, -30, 0};
  s.ground.u_axis = Eigen::Vector3d::UnitX();
  s.ground.v_axis = Eigen::Vector3d::UnitY();
  s.ground.size_m = {36, 50};
  s.ground.texel_m = 0.25;
  // The wall's east face (normal +E: u north, v up), where the morning shadow reaches.
  s.wall_face.name = "wall";
  s.wall_face.origin_enu = {-16, -12, 0};
  s.wall_face.u_axis = Eigen::Vector3d::UnitY();
  s.wall_face.v_axis = Eigen::Vector3d::UnitZ();
  s.wall_face.size_m = {26, 8};
  s.wall_face.texel_m = 0.25;
  s.look.walls.push_back({s.wall_face, {0.55, 0.52, 0.48}});
  // Tags on stands along the walk (0.6 m, centres 0.55-0.75 m up, facing the walker), 6 m ahead
  // of the path, and two lying on the ground nearer: surveyed corners for the HMD's pose.
  int id = 0;
  for (double x = -16; x <= 20.01; x += 4, ++id)
    s.look.tags.push_back({id, {x, -28.0 + ((id % 2) ? 0.7 : 0.0), 0.55 + 0.1 * (id % 3)}, 0.6, (id % 3 - 1) * 10.0, true});
  for (double x : {-2.0, 8.0}) s.look.tags.push_back({id++, {x, -30.0, 0}, 0.9, 0, false});
  // Three larger ones near the building (1 m, 20 m from the walk): the long baseline that holds
  // the pose's rotation where the shadows are, 30 m away (6 m of tags alone leave ~0.2 deg).
  for (const Eigen::Vector3d& c : {Eigen::Vector3d(-14, -13, 0.9), Eigen::Vector3d(11, -14, 0.9), Eigen::Vector3d(19, -5, 0.9)})
    s.look.tags.push_back({id++, c, 1.0, 0, true});
  return s;
}

}  // namespace skyshade::sim
