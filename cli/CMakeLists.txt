add_executable(skyshade
  main.cpp args.cpp limit_options.cpp cli_io.cpp cmd_model.cpp cmd_sun.cpp cmd_dome.cpp cmd_site.cpp cmd_demo.cpp
  cmd_radiometry.cpp cmd_sky.cpp cmd_luminance.cpp cmd_bake.cpp cmd_relight.cpp
  # @anchor cli-detect
  cmd_board.cpp cmd_detect.cpp
  # @anchor cli-solve
  cmd_calibrate.cpp
  # @anchor cli-capture-record
  cmd_capture.cpp cmd_recording.cpp
  # @anchor cli-capture-aravis
  cmd_cameras.cpp
  # @anchor cli-register
  cmd_register.cpp
  # @anchor cli-render
  cmd_render.cpp
  # @anchor cli-session
  session_cli.cpp cmd_replay.cpp cmd_live.cpp cmd_sky_record.cpp cmd_sky_target.cpp cmd_session_simulate.cpp
)
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs)
target_link_libraries(skyshade PRIVATE
  skyshade::calib skyshade::luminance skyshade::runtime skyshade::capture skyshade::sim skyshade::session
  nlohmann_json::nlohmann_json opencv_core opencv_imgproc opencv_imgcodecs skyshade::compile_options)
