# calib: the bottom layer. Camera models (mrcal), the sun (own SPA), time, the site frame
# (GeographicLib), and the error types every module shares.
skyshade_module(calib
  SOURCES
    src/error.cpp
    src/camera_model.cpp
    src/time.cpp
    src/sun.cpp
    src/site_frame.cpp
  PUBLIC_DEPS Eigen3::Eigen
  PRIVATE_DEPS Mrcal::mrcal GeographicLib::GeographicLib)
