# luminance: sky radiance -> S_i per dome cell. Holds the geodesic dome runtime/ shares.
skyshade_module(luminance
  SOURCES src/dome.cpp
  PUBLIC_DEPS skyshade::calib Eigen3::Eigen)
