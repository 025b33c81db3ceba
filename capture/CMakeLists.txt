# capture: camera sources (Aravis, V4L2), HDR brackets, recording and replay. The only module that
# links Aravis and V4L2. docs/CAPTURE.md.
set(CAPTURE_SOURCES
  src/clock.cpp
  src/frame.cpp
  # @anchor capture-sources-record (recorder, replay, v4l2)
  src/crc32c.cpp src/recording_format.cpp src/recorder.cpp src/recording_check.cpp
  src/replay_source.cpp src/v4l2_source.cpp src/v4l2_devices.cpp src/open_source.cpp
  # @anchor capture-sources-aravis (aravis, bracket, auto exposure)
  src/aravis_source.cpp src/bracket.cpp src/exposure_lag.cpp src/auto_exposure.cpp
)
set(CAPTURE_PRIVATE_DEPS)
# @anchor capture-deps-record
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBV4L2 REQUIRED IMPORTED_TARGET libv4l2)
list(APPEND CAPTURE_PRIVATE_DEPS opencv_core opencv_imgproc opencv_imgcodecs
     nlohmann_json::nlohmann_json PkgConfig::LIBV4L2 Threads::Threads)
find_package(Threads REQUIRED)
# @anchor capture-deps-aravis
find_package(PkgConfig REQUIRED)
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
list(APPEND CAPTURE_PRIVATE_DEPS PkgConfig::ARAVIS)
skyshade_module(capture
  SOURCES ${CAPTURE_SOURCES}
  PUBLIC_DEPS skyshade::base
  PRIVATE_DEPS ${CAPTURE_PRIVATE_DEPS})
