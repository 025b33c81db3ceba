#pragma once
// The demo site of `skyshade session simulate` (docs/SESSION.md "The demo session"): its real
// things in ENU (the site origin at the pagoda's centre on the ground): the tags on stands and on
// the ground with their surveyed places, the wall, the ground and wall shadowing planes. Shared
// by the command, the pose tracker's test and bench_pose_track.
#include <Eigen/Core>

#include "skyshade/runtime/shadow_plane.hpp"
#include "skyshade/sim/site_sim.hpp"

namespace skyshade::sim {

struct DemoSite {
  Eigen::Matrix4d T_enu_model = Eigen::Matrix4d::Identity();
  SiteLook look;
  runtime::ShadowPlane ground, wall_face;
  Eigen::Vector3d wall_min{-16.5, -12, 0}, wall_max{-16, 14, 8};
};

DemoSite demo_site();

}  // namespace skyshade::sim
