#pragma once
// Synthetic views of a board with exact truth: rendered through any mrcal camera model by
// supersampled inverse mapping (each sample's ray intersects the board plane), then blur,
// vignetting and noise. For tests and benchmarks of detection and calibration.
#include <array>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "skyshade/calib/board.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/calib/detect.hpp"

namespace skyshade::sim {

struct RenderOptions {
  int supersample = 4;          // samples per pixel along each axis
  double blur_sigma_px = 0.7;   // Gaussian blur after sampling (0 = none)
  double noise_sigma = 2.0;     // Gaussian noise, grey levels (0 = none)
  double vignetting = 0.3;      // brightness falls by this fraction towards the image corner
  double black = 30.0;          // grey level of the board's black
  double white = 220.0;         // grey level of the board's white
  double background = 110.0;    // grey level beyond the board (rays that miss it)
  unsigned seed = 1;            // noise
  void validate() const;        // throws InvalidArgument
};

struct RenderedView {
  calib::GrayImage image;
  // Exact projections of the lattice points (row-major); weight 1 where the point is in front of
  // the board's visible side and inside the imager, -1 otherwise.
  std::vector<Eigen::Vector3d> truth_px;
};

// rt_cam_board: mrcal rt (Rodrigues r, then t) mapping board-frame points into the camera.
RenderedView render_board_view(const calib::BoardDefinition& board, const calib::CameraModel& model,
                               const std::array<double, 6>& rt_cam_board,
                               const RenderOptions& options = {});

}  // namespace skyshade::sim
