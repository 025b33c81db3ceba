# calib: camera models (mrcal), the sun (own SPA), time, the site frame (GeographicLib); boards,
# tag detection, the mrcal solve and its report; site registration (Ceres).
set(CALIB_SOURCES
  src/camera_model.cpp
  src/time.cpp
  src/sun.cpp
  src/site_frame.cpp
  # @anchor calib-sources-detect
  src/board.cpp src/detect.cpp src/tag_refine.cpp src/kalibr_family.cpp
  src/chessboard_detect.cpp
  # @anchor calib-sources-solve
  src/corners_vnl.cpp
  src/calibrate.cpp
  src/lm_solve.cpp
  src/uncertainty.cpp
  src/optimization_inputs.cpp src/npz_writer.cpp
  src/cross_validate.cpp
  src/calib_report.cpp
  # @anchor calib-sources-register
  src/site_file.cpp
  src/registration.cpp
  src/sun_track.cpp
)
set(CALIB_PRIVATE_DEPS Mrcal::mrcal GeographicLib::GeographicLib)
# @anchor calib-deps-detect
find_package(apriltag REQUIRED)
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs calib3d aruco)
find_package(Threads REQUIRED)
list(APPEND CALIB_PRIVATE_DEPS apriltag::apriltag opencv_core opencv_imgproc opencv_imgcodecs opencv_calib3d
  opencv_aruco nlohmann_json::nlohmann_json Threads::Threads)
# @anchor calib-deps-solve
list(APPEND CALIB_PRIVATE_DEPS cholmod nlohmann_json::nlohmann_json)  # Jacobian from mrcal_optimizer_callback; report JSON
find_package(ZLIB REQUIRED)
list(APPEND CALIB_PRIVATE_DEPS ZLIB::ZLIB)  # the deflated .npz of a model's optimization_inputs
# @anchor calib-deps-register
find_package(Ceres 2.1 REQUIRED)
list(APPEND CALIB_PRIVATE_DEPS Ceres::ceres nlohmann_json::nlohmann_json)
skyshade_module(calib
  SOURCES ${CALIB_SOURCES}
  PUBLIC_DEPS skyshade::base Eigen3::Eigen
  PRIVATE_DEPS ${CALIB_PRIVATE_DEPS})
