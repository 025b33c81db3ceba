# runtime: bake, store, recombine, shade, composite (issue: Runtime). For now: shadowing planes.
skyshade_module(runtime
  SOURCES src/shadow_plane.cpp
  PUBLIC_DEPS skyshade::luminance skyshade::calib Eigen3::Eigen)
