# Benchmarks: each prints run time against error on data with known truth, side by side with
# the naive method, as ratios. Results and the commands that made them: docs/BENCHMARKS.md.
function(skyshade_bench name)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE ${ARGN} skyshade::compile_options)
endfunction()
skyshade_bench(bench_sun skyshade::calib)
skyshade_bench(bench_dome skyshade::luminance)
skyshade_bench(bench_camera_model skyshade::calib Mrcal::mrcal)
find_package(OpenCV 4.6 REQUIRED COMPONENTS core photo)
skyshade_bench(bench_luminance skyshade::sim skyshade::luminance opencv_core opencv_photo)
# OpenCV's own HDR merges (photo) are the comparison in bench_hdr.
skyshade_bench(bench_hdr skyshade::luminance opencv_core opencv_photo)
skyshade_bench(bench_recombine skyshade::runtime_testing nlohmann_json::nlohmann_json)
skyshade_bench(bench_sun_band skyshade::runtime nlohmann_json::nlohmann_json)
# @anchor bench-detect
skyshade_bench(bench_detect skyshade::sim skyshade::calib)
target_compile_definitions(bench_detect PRIVATE SKYSHADE_FIXTURES_DIR="${PROJECT_SOURCE_DIR}/fixtures")
# @anchor bench-refine
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgcodecs)
skyshade_bench(bench_refine skyshade::sim skyshade::calib opencv_core opencv_imgcodecs)
# @anchor bench-solve
skyshade_bench(bench_calibrate skyshade::calib)
# @anchor bench-capture-record
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgcodecs)
skyshade_bench(bench_capture_record skyshade::sim skyshade::capture opencv_core opencv_imgcodecs)
# @anchor bench-capture-aravis
skyshade_bench(bench_capture_aravis skyshade::capture)
# @anchor bench-register
find_package(OpenCV 4.6 REQUIRED COMPONENTS core calib3d)
skyshade_bench(bench_registration skyshade::calib opencv_core opencv_calib3d)
target_compile_definitions(bench_registration PRIVATE SKYSHADE_FIXTURES_DIR="${PROJECT_SOURCE_DIR}/fixtures")
# @anchor bench-render
skyshade_bench(bench_shading skyshade::sim skyshade::runtime skyshade::luminance nlohmann_json::nlohmann_json)
# @anchor bench-shadows
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs)
skyshade_bench(bench_shadows skyshade::sim skyshade::runtime skyshade::luminance nlohmann_json::nlohmann_json opencv_core opencv_imgproc
               opencv_imgcodecs)
# @anchor bench-session
skyshade_bench(bench_session skyshade::sim skyshade::runtime skyshade::luminance skyshade::calib nlohmann_json::nlohmann_json opencv_core
               opencv_imgcodecs)
# The live loop over a long simulated session, through the CLI (issue 24 item 5).
skyshade_bench(bench_long_session nlohmann_json::nlohmann_json)
# @anchor bench-pose-track
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs)
skyshade_bench(bench_pose_track skyshade::sim skyshade::runtime skyshade::calib nlohmann_json::nlohmann_json opencv_core
               opencv_imgproc opencv_imgcodecs)
# @anchor probe-overlap
# Not a stage's benchmark: how much work this machine hides under a memory stream (the
# recombination's bandwidth goal), docs/BENCHMARKS.md.
skyshade_bench(probe_overlap)
# @anchor bench-model-load
skyshade_bench(bench_model_load skyshade::runtime)
