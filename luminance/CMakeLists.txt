# luminance: sky radiance -> S_i per dome cell, the sun as its own light, SH9 of the sky.
# Holds the geodesic dome (runtime/ uses it). The sky simulator lives in sim/.
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs)
skyshade_module(luminance
  SOURCES
    src/dome.cpp
    src/image.cpp
    src/radiometry.cpp
    src/radiometry_fit.cpp
    src/sky_cells.cpp
    src/sh9.cpp
    src/sky_json.cpp
    src/radiance_skyvec.cpp
  PUBLIC_DEPS skyshade::calib Eigen3::Eigen
  PRIVATE_DEPS opencv_core opencv_imgproc opencv_imgcodecs nlohmann_json::nlohmann_json)
