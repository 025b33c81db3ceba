#pragma once
// The compositor (docs/RUNTIME.md "Compositor"): OpenGL 3.3 core through EGL (surfaceless)
// renders the shaded model and the shadowing planes from the HMD camera's pose through its
// mrcal lens model, over the HMD camera's frame:
//   1. a pinhole render (FBO) covering the lens's field up to max_half_angle_deg: the planes'
//      attenuation alpha (RGB) in one texture, the model's premultiplied colour + coverage in
//      another;
//   2. a warp: for each output pixel a precomputed lookup (RG32F: where mrcal's unprojection of
//      the pixel lands in the pinhole image; negative = outside its field) samples both;
//   3. out = background * (1 - alpha) * (1 - coverage) + model colour, then read back as RGB8.
// Pixel (x, y) of every image is texel (x, y) of its texture (row 0 first) and window pixel
// (x + 0.5, y + 0.5): no flips anywhere.
#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/runtime/recombine.hpp"
#include "skyshade/runtime/shadow_plane.hpp"

namespace skyshade::runtime {

struct RgbImage {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgb;  // height x width x 3, row 0 = top
  std::uint8_t at(int x, int y, int c) const {
    return rgb[(static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)) * 3 +
               static_cast<std::size_t>(c)];
  }
};

// Where the distortion warp (step 2) runs. On a software rasteriser (Mesa llvmpipe) the GPU
// pass costs ~20 ns a pixel whatever it does; the CPU warp reads the two pinhole images back and
// resamples only the pixels a shadow or the model touches (the rest are copied).
enum class WarpOn : std::uint8_t { kAutomatic, kGpu, kCpu };

struct CompositorOptions {
  WarpOn warp = WarpOn::kAutomatic;   // automatic: the CPU under a software renderer
  double supersample = 1.5;           // pinhole focal = this x the lens's focal at its centre
  double max_half_angle_deg = 75;     // the pinhole covers rays up to this far off its axis
  int max_pinhole_px = 4096;          // a side; the focal shrinks to fit
  double near_m = 0.05, far_m = 1e5;  // depth range of the pinhole render
  bool srgb = true;                   // background and output are sRGB-encoded: the
                                      // attenuation applies to linear values (false: to the
                                      // 8-bit values as they are)
  void validate() const;              // InvalidArgument
};

// The pinhole camera the model is rasterised through (camera frame x right, y down, z fwd).
struct PinholeCamera {
  int width_px = 0, height_px = 0;
  double f_px = 0, cx_px = 0, cy_px = 0;
};

struct CompositorTimings {
  double ms_upload = 0, ms_draw = 0, ms_warp = 0, ms_readback = 0;
};

class Compositor {
 public:
  // Creates the EGL context (IoError when EGL/GL is unavailable, with the reason), builds the
  // lookup from the lens model (InvalidArgument for an imager over 8192 px a side).
  explicit Compositor(const calib::CameraModel& hmd, const CompositorOptions& options = {});
  ~Compositor();
  Compositor(Compositor&&) noexcept;
  Compositor& operator=(Compositor&&) noexcept;

  const PinholeCamera& pinhole() const;
  std::size_t pixels_outside_pinhole() const;  // output pixels that show only the background
  std::string gl_renderer() const;
  bool warps_on_cpu() const;

  // The model: 3 ENU corners per triangle (static), colours per corner (linear, premultiplied
  // display values in [0, 1]; clamped; non-finite -> 0). InvalidArgument on a size mismatch.
  void set_model(const std::vector<Eigen::Vector3f>& positions_enu);
  void set_model_colours(const std::vector<Eigen::Vector3f>& colour_rgb);
  // The shadowing planes (validated), then one alpha image per plane per frame (its size must
  // be the plane's columns x rows). Values are clamped to [0, 1]; NaN -> 0.
  void set_planes(const std::vector<ShadowPlane>& planes);
  void set_plane_alpha(std::size_t plane, const PlaneImage& alpha);

  // One frame. T_cam_enu maps ENU points into the HMD camera frame (4x4 rigid). The
  // background must have the lens model's imager size.
  RgbImage render(const Eigen::Matrix4d& T_cam_enu, const RgbImage& background, CompositorTimings* timings = nullptr);

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace skyshade::runtime
