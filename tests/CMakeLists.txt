find_package(GTest REQUIRED)
find_program(SKYSHADE_SYSTEM_PYTHON NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH)
if(NOT SKYSHADE_SYSTEM_PYTHON)
  message(FATAL_ERROR "tests need Debian's /usr/bin/python3 (python3-mrcal is built for it)")
endif()

set(SKYSHADE_EXTERNAL_DIR "${PROJECT_SOURCE_DIR}/../shared/external" CACHE PATH
    "Real data nobody on the project made (../shared/external)")

# skyshade_test(NAME LIBS... [COST N] [FIXTURES F]): COST for the long ones, so that CTest starts
# them first; FIXTURES for the CTest fixtures its cases read (e.g. demo_basis, below).
function(skyshade_test name)
  cmake_parse_arguments(T "" "COST;FIXTURES" "" ${ARGN})
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE ${T_UNPARSED_ARGUMENTS} GTest::gtest_main skyshade::compile_options)
  target_compile_definitions(${name} PRIVATE
    SKYSHADE_FIXTURES_DIR="${PROJECT_SOURCE_DIR}/fixtures"
    SKYSHADE_EXTERNAL_DIR="${SKYSHADE_EXTERNAL_DIR}")
  set(props)
  if(T_COST)
    list(APPEND props COST ${T_COST})
  endif()
  if(T_FIXTURES)
    list(APPEND props FIXTURES_REQUIRED ${T_FIXTURES})
  endif()
  if(props)
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES ${props})
  else()
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
  endif()
endfunction()

include(GoogleTest)
# base/: the number parser (issue 28).
skyshade_test(test_base skyshade::base nlohmann_json::nlohmann_json)
skyshade_test(test_camera_model skyshade::calib)
skyshade_test(test_sun skyshade::calib)
skyshade_test(test_site_frame skyshade::calib)
skyshade_test(test_dome skyshade::luminance)
skyshade_test(test_shadow_plane skyshade::runtime)

# mrcal's own Python is the reference for projection (to 1e-6 px / 1e-9 rad).
add_test(NAME mrcal_python_crosscheck
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/mrcal_crosscheck.py $<TARGET_FILE:skyshade>
          ${PROJECT_SOURCE_DIR}/fixtures/camera-models/figueroa-splined.cameramodel
          ${PROJECT_SOURCE_DIR}/fixtures/camera-models/figueroa-opencv8.cameramodel
          ${PROJECT_SOURCE_DIR}/fixtures/camera-models/fisheye200-splined.cameramodel)
# The module layering of docs/ARCHITECTURE.md: includes, links and third-party owners per module.
add_test(NAME layering
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/layering_test.py ${PROJECT_SOURCE_DIR})
# The CLI contracts, checked from outside by running the executable.
# One CTest entry per class, so that they run in parallel (together ~2 min, ~6 under ASan).
set(SKYSHADE_CLI_CONTRACT_CLASSES Help Model UntrustedInputs Numbers Limits Sun Dome Site Luminance FieldFits Radiance Demo)
foreach(class IN LISTS SKYSHADE_CLI_CONTRACT_CLASSES)
  add_test(NAME cli_contract.${class}
    COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/cli_contract_test.py $<TARGET_FILE:skyshade>
            ${PROJECT_SOURCE_DIR} ${class})
endforeach()
add_test(NAME cli_contract.every_class_runs
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/cli_contract_test.py $<TARGET_FILE:skyshade>
          ${PROJECT_SOURCE_DIR} --expect-classes ${SKYSHADE_CLI_CONTRACT_CLASSES})
skyshade_test(test_radiometry skyshade::luminance)
skyshade_test(test_radiometry_fit skyshade::sim skyshade::luminance COST 60)
skyshade_test(test_sky_simulator skyshade::sim skyshade::luminance)
skyshade_test(test_sky_cells skyshade::sim skyshade::luminance COST 300)
skyshade_test(test_sky_json skyshade::luminance nlohmann_json::nlohmann_json)
skyshade_test(test_radiance_sky skyshade::sim skyshade::luminance skyshade::runtime)
skyshade_test(test_runtime_mesh skyshade::runtime)
skyshade_test(test_runtime_gltf skyshade::runtime nlohmann_json::nlohmann_json)
skyshade_test(test_runtime_bake skyshade::runtime)
skyshade_test(test_runtime_store skyshade::runtime)
skyshade_test(test_runtime_recombine skyshade::runtime_testing)
skyshade_test(test_site_sim skyshade::sim skyshade::runtime)
skyshade_test(test_image_io skyshade::luminance)
# @anchor tests-detect
skyshade_test(test_board skyshade::calib)
skyshade_test(test_detect skyshade::sim skyshade::calib)
# Kalibr's AprilGrid and checkerboard: import, print, renders, the real D435i frames.
skyshade_test(test_kalibr skyshade::sim skyshade::calib)
# Symmetric chessboards (issue 26): the order rule, half-turned images, mirrored views, the real
# BoofCV fisheye set (~30 s in all, more under load: a COST so that they start early).
add_executable(test_chessboard_symmetric test_chessboard_symmetric.cpp)
target_link_libraries(test_chessboard_symmetric PRIVATE skyshade::sim skyshade::calib GTest::gtest_main
                      skyshade::compile_options)
target_compile_definitions(test_chessboard_symmetric PRIVATE SKYSHADE_FIXTURES_DIR="${PROJECT_SOURCE_DIR}/fixtures"
                           SKYSHADE_EXTERNAL_DIR="${SKYSHADE_EXTERNAL_DIR}")
gtest_discover_tests(test_chessboard_symmetric DISCOVERY_TIMEOUT 60 PROPERTIES COST 500)
# The refinement's tail on imperfect renders (detect_imperfect.hpp: JPEG through OpenCV).
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgcodecs)
skyshade_test(test_detect_refine skyshade::sim skyshade::calib opencv_core opencv_imgcodecs COST 400)
# @anchor tests-solve
skyshade_test(test_calibrate_vnl skyshade::calib)
skyshade_test(test_calibrate skyshade::calib)
# skyshade calibrate through the CLI on mrcal-made synthetic corners; mrcal's Python reads the model.
# mrcal's Python and command-line tools on skyshade's models (optimization_inputs, uncertainty,
# cross-validation); the plots need gnuplot.
add_test(NAME mrcal_tools_crosscheck
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/mrcal_tools_crosscheck.py $<TARGET_FILE:skyshade>
          ${CMAKE_CURRENT_BINARY_DIR}/mrcal_tools_crosscheck)
add_test(NAME calibrate_crosscheck
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/calibrate_crosscheck.py $<TARGET_FILE:skyshade>
          ${CMAKE_CURRENT_BINARY_DIR}/calibrate_crosscheck)
# board -> rendered views -> detect --tags / --board (corners.vnl read by mrcal) -> calibrate --images.
add_test(NAME board_calibrate_cli
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/board_calibrate_cli_test.py $<TARGET_FILE:skyshade>
          ${CMAKE_CURRENT_BINARY_DIR}/board_calibrate_cli)
# @anchor tests-capture-record
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgcodecs)
skyshade_test(test_recording skyshade::capture opencv_core opencv_imgcodecs)
skyshade_test(test_v4l2 skyshade::sim skyshade::capture opencv_core opencv_imgcodecs)
add_test(NAME capture_cli
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/capture_cli_test.py $<TARGET_FILE:skyshade>)
# @anchor tests-capture-aravis
skyshade_test(test_bracket skyshade::capture)
skyshade_test(test_auto_exposure skyshade::capture)
# Aravis over loopback: the in-process fake camera and arv-fake-gv-camera-0.8. Two network fakes
# on 127.0.0.1 mix their traffic, so every test of this binary holds one lock.
find_package(PkgConfig REQUIRED)
pkg_check_modules(ARAVIS_TEST REQUIRED IMPORTED_TARGET aravis-0.8)
find_program(SKYSHADE_ARV_FAKE_GV_CAMERA arv-fake-gv-camera-0.8)
add_executable(test_aravis test_aravis.cpp)
target_link_libraries(test_aravis PRIVATE skyshade::capture PkgConfig::ARAVIS_TEST
                      GTest::gtest_main skyshade::compile_options)
target_compile_definitions(test_aravis PRIVATE
  SKYSHADE_ARV_FAKE_GV_CAMERA="${SKYSHADE_ARV_FAKE_GV_CAMERA}")
# Not RUN_SERIAL (it was, while AravisSubprocess.KilledCamera... asserted wall-clock bounds and
# missed them under load): its pass/fail now rests on the source's events and counts, and the
# whole binary passes with three busy loops on two cores (docs/CI.md). ~35 s in all.
gtest_discover_tests(test_aravis DISCOVERY_TIMEOUT 60
  PROPERTIES RESOURCE_LOCK aravis_loopback TIMEOUT 120)
# @anchor tests-register
skyshade_test(test_registration skyshade::calib)
# skyshade register on the example site and its inputs with exact truth (fixtures/site).
add_test(NAME register_cli
  COMMAND $<TARGET_FILE:skyshade> register --site ${PROJECT_SOURCE_DIR}/fixtures/site/asuka-site.json
          --sun-track ${PROJECT_SOURCE_DIR}/fixtures/site/sun-track.csv --tags ${PROJECT_SOURCE_DIR}/fixtures/site/tags.json
          --out ${CMAKE_CURRENT_BINARY_DIR}/registration.json --json)
# @anchor tests-render
skyshade_test(test_compositor skyshade::runtime)
skyshade_test(test_shading skyshade::sim skyshade::runtime)
add_test(NAME runtime_cli
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/runtime_cli_test.py $<TARGET_FILE:skyshade>)
# @anchor tests-session
skyshade_test(test_session skyshade::sim skyshade::runtime)
# The demo's basis (`skyshade bake --dome geodesic:8 --samples 4`), baked once for every test that
# replays the demo: each GoogleTest case is its own process, and the bake is the longest part of
# a short case under ASan. A test run by hand without it bakes its own.
set(SKYSHADE_DEMO_BASIS ${CMAKE_CURRENT_BINARY_DIR}/demo-geodesic8.basis)
add_test(NAME demo_basis_bake
  COMMAND skyshade bake --scene ${PROJECT_SOURCE_DIR}/fixtures/demo-session/scene.json --dome geodesic:8 --samples 4
          --out ${SKYSHADE_DEMO_BASIS} --quiet)
set_tests_properties(demo_basis_bake PROPERTIES FIXTURES_SETUP demo_basis COST 5000)
# The session library: the demo recording through the loop in C++.
skyshade_test(test_session_loop skyshade::session COST 60 FIXTURES demo_basis)
target_compile_definitions(test_session_loop PRIVATE SKYSHADE_DEMO_BASIS="${SKYSHADE_DEMO_BASIS}")
# The pose tracker on rendered walks (~150 HMD frames rendered and tracked; ~110 under the sanitizers).
skyshade_test(test_pose_tracker skyshade::sim skyshade::runtime opencv_core opencv_imgcodecs COST 200)
# The CLI's header-only plot helpers (the CLI itself is tested through its commands, below).
skyshade_test(test_cli_plot skyshade::session)
target_include_directories(test_cli_plot PRIVATE ${PROJECT_SOURCE_DIR}/cli)
# The session's sky loop end to end through the CLI: sky record -> bake -> replay.
add_test(NAME session_cli
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/session_cli_test.py $<TARGET_FILE:skyshade>
          ${PROJECT_SOURCE_DIR})
# The whole loop on the committed demo recording: HMD poses, composites, faults, determinism.
add_test(NAME session_demo
  COMMAND ${SKYSHADE_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/session_demo_test.py $<TARGET_FILE:skyshade>
          ${PROJECT_SOURCE_DIR} ${SKYSHADE_DEMO_BASIS})
set_tests_properties(session_demo PROPERTIES FIXTURES_REQUIRED demo_basis)

# The longest entries start first (CTest runs higher COST first; a fresh clone has no timing data
# of its own), so that they overlap the many short GoogleTest cases instead of finishing alone.
set_tests_properties(session_demo board_calibrate_cli session_cli capture_cli calibrate_crosscheck runtime_cli
                     mrcal_tools_crosscheck
                     cli_contract.UntrustedInputs cli_contract.Luminance cli_contract.Radiance cli_contract.Model
                     cli_contract.Demo
                     PROPERTIES COST 1000)
