# calib: the bottom layer. Camera models (mrcal), the sun (own SPA), time, the site frame
# (GeographicLib), and the error types every module shares; boards, tag detection, the mrcal
# solve and its report; site registration (Ceres).
set(CALIB_SOURCES
  src/error.cpp
  src/camera_model.cpp
  src/time.cpp
  src/sun.cpp
  src/site_frame.cpp
  # @anchor calib-sources-detect
  # @anchor calib-sources-solve
  src/corners_vnl.cpp
  # @anchor calib-sources-register
)
set(CALIB_PRIVATE_DEPS Mrcal::mrcal GeographicLib::GeographicLib)
# @anchor calib-deps-detect
# @anchor calib-deps-solve
# @anchor calib-deps-register
skyshade_module(calib
  SOURCES ${CALIB_SOURCES}
  PUBLIC_DEPS Eigen3::Eigen
  PRIVATE_DEPS ${CALIB_PRIVATE_DEPS})
