# sim: the simulators with exact truth that tests, benchmarks, the demo and `skyshade session
# simulate` use: CIE skies through any lens (sky_simulator), the site seen by the HMD camera and
# the true shadow attenuation (site_sim), board views (board_render), the recorded sky
# time-lapse (sky_timelapse), an in-memory UVC camera (fake_uvc_device). It sits above every
# module it simulates; no module links it (tests/layering_test.py checks).
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs)
skyshade_module(sim
  SOURCES
    src/sky_simulator.cpp
    src/calibration_targets.cpp
    src/site_sim.cpp
    src/demo_site.cpp
    src/board_render.cpp
    src/sky_timelapse.cpp
    src/fake_uvc_device.cpp
  PUBLIC_DEPS skyshade::runtime skyshade::luminance skyshade::calib skyshade::capture Eigen3::Eigen
  PRIVATE_DEPS opencv_core opencv_imgproc opencv_imgcodecs nlohmann_json::nlohmann_json)
