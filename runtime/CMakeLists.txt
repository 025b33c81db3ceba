# runtime: bake (Embree), basis store (mmap), per-frame recombination; shadowing planes and the
# scene file. docs/RUNTIME.md.
find_package(embree 3 REQUIRED)
find_package(Threads REQUIRED)
# glTF 2.0 (runtime/gltf_mesh): Debian builds tinygltf as a shared library (README.Debian), so
# no TINYGLTF_IMPLEMENTATION here and no warnings to relax.
find_package(TinyGLTF REQUIRED)
skyshade_module(runtime
  SOURCES
    src/shadow_plane.cpp
    src/mesh.cpp
    src/gltf_mesh.cpp
    src/scene.cpp
    src/ray_caster.cpp
    src/bake.cpp
    src/basis_store.cpp
    src/recombine.cpp
    src/session.cpp
    # @anchor runtime-sources-render
    src/egl_context.cpp
    src/compositor.cpp
    src/shading.cpp
    src/hmd_view.cpp
    src/pose_tracker.cpp
  PUBLIC_DEPS skyshade::luminance skyshade::calib Eigen3::Eigen
  PRIVATE_DEPS embree nlohmann_json::nlohmann_json Threads::Threads TinyGLTF::TinyGLTF)
# Test and benchmark support (runtime/testing/: the recombiner's probe), never a public header:
# only tests/ and bench/ link this; recombine.cpp implements it.
target_include_directories(skyshade_runtime PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/testing)
add_library(skyshade_runtime_testing INTERFACE)
add_library(skyshade::runtime_testing ALIAS skyshade_runtime_testing)
target_include_directories(skyshade_runtime_testing INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/testing)
target_link_libraries(skyshade_runtime_testing INTERFACE skyshade::runtime)
# render (shading, compositor)
find_package(PkgConfig REQUIRED)
pkg_check_modules(SKYSHADE_EGL REQUIRED IMPORTED_TARGET egl opengl)
target_link_libraries(skyshade_runtime PRIVATE PkgConfig::SKYSHADE_EGL)
