# session: the live/replay loop over runtime (sky engine, HMD view) and capture (frames): the
# brackets, the HMD frames, their records, the report and its plots; the sun's track from a
# recording. `skyshade replay` and `skyshade live` are feeds over it. docs/SESSION.md.
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(Threads REQUIRED)
skyshade_module(session
  SOURCES
    src/loop.cpp
    src/plots.cpp
    src/recorded_frames.cpp
    src/recording_feed.cpp
    src/sun_track.cpp
    src/truth.cpp
    src/svg.cpp
    src/dome_plot.cpp
  PUBLIC_DEPS skyshade::runtime skyshade::capture skyshade::luminance skyshade::calib skyshade::base Eigen3::Eigen
  PRIVATE_DEPS nlohmann_json::nlohmann_json opencv_core opencv_imgproc opencv_imgcodecs Threads::Threads)
