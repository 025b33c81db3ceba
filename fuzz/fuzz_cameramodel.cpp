// .cameramodel files (mrcal's format through skyshade's pre-scan and validation).
#include <vector>

#include "fuzz_support.hpp"
#include "skyshade/calib/camera_model.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  skyshade::fuzz::expect_only_skyshade_errors([&] {
    const auto model = skyshade::calib::CameraModel::parse(skyshade::fuzz::text_of(data, size), "fuzz.cameramodel");
    // A model that loads must also project and unproject without crashing.
    const std::vector<Eigen::Vector2d> q = {{0, 0}, {model.width_px() / 2.0, model.height_px() / 2.0}};
    std::vector<skyshade::calib::PointStatus> status;
    const auto rays = model.unproject(q, &status);
    model.project(rays, &status);
  });
  return 0;
}
