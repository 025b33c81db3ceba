cmake_minimum_required(VERSION 3.25)
project(skyshade VERSION 0.1.0 LANGUAGES C CXX)

# Layering (docs/ARCHITECTURE.md): base <- calib <- luminance <- runtime; base <- capture; cli on top.
# tests/layering_test.py checks every module's includes and links against that table.
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "" FORCE)
endif()

option(SKYSHADE_WERROR "Treat warnings as errors" OFF)
option(SKYSHADE_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(SKYSHADE_BUILD_TESTS "Build the test suite" ON)
option(SKYSHADE_BUILD_BENCH "Build the benchmarks" ON)

list(APPEND CMAKE_MODULE_PATH "${PROJECT_SOURCE_DIR}/cmake")
include(SkyshadeCompileOptions)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(GeographicLib REQUIRED)
find_package(Mrcal REQUIRED)

add_subdirectory(base)
add_subdirectory(calib)
add_subdirectory(luminance)
add_subdirectory(runtime)
add_subdirectory(capture)
add_subdirectory(sim)
add_subdirectory(cli)

if(SKYSHADE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(SKYSHADE_BUILD_BENCH)
  add_subdirectory(bench)
endif()
