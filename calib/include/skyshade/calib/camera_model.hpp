#pragma once
// Camera models over libmrcal: read/write .cameramodel files, batched project/unproject for
// every mrcal 2.2 lens model, with an explicit validity status per point.
//
// Frames (docs/CONVENTIONS.md): camera x right, y down, z forward; pixel (0,0) is the centre of
// the top-left pixel. The model's extrinsics are mrcal's rt_cam_ref (Rodrigues r, then t) mapping
// points in the reference frame into the camera frame.
#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

namespace skyshade::calib {

// Why a point did or did not (un)project. Values are stable (written to files).
enum class PointStatus : std::uint8_t {
  kOk = 0,
  kNotFinite = 1,       // the input had a NaN or an infinity
  kBehindCamera = 2,    // the lens model cannot represent this ray (e.g. z <= 0 for OPENCV*)
  kOutsideImager = 3,   // projects outside [-0.5, W-0.5] x [-0.5, H-0.5]; the value is still given
  kOutsideKnots = 4,    // splined model: outside the region the spline's knots define
  kFailed = 5,          // unprojection did not converge (round trip off by more than tolerance)
};
std::string_view to_string(PointStatus status);

// True where a result value is meaningful (kOk, or kOutsideImager whose value is still exact).
inline bool has_value(PointStatus status) {
  return status == PointStatus::kOk || status == PointStatus::kOutsideImager;
}

// Throws InvalidArgument unless `name` is a lens model mrcal 2.2 knows, configured inside the
// domain mrcal accepts without aborting (splines: order 2 or 3, Nx and Ny at least order + 1 and
// at most 1000, fov_x_deg in (0, 360)).
void validate_lensmodel_name(const std::string& name);

// Bounds on what CameraModel::load reads (issue 28: untrusted files).
inline constexpr std::uint64_t kMaxCameraModelBytes = 256u << 20;

class CameraModel {
 public:
  // Loads a .cameramodel file (including mrcal Python's big files with optimization_inputs,
  // which are parsed and ignored). Only a regular file of at most kMaxCameraModelBytes.
  // Throws IoError / ParseError / InvalidArgument.
  static CameraModel load(const std::string& path);
  // Parses .cameramodel text; source_name is only used in error messages.
  static CameraModel parse(std::string_view text, const std::string& source_name = "<string>");
  // Builds a model from parts. lensmodel: a full mrcal name, e.g.
  // "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170".
  static CameraModel from_parameters(const std::string& lensmodel, std::vector<double> intrinsics,
                                     int width_px, int height_px,
                                     const std::array<double, 6>& rt_cam_ref = {});

  CameraModel(CameraModel&&) noexcept;
  CameraModel& operator=(CameraModel&&) noexcept;
  CameraModel(const CameraModel& other);
  CameraModel& operator=(const CameraModel& other);
  ~CameraModel();

  // Writes a .cameramodel file mrcal's tools read: every number with %.17g, and the
  // optimization_inputs when the model has them (a calibration's; never a loaded file's).
  void save(const std::string& path) const;

  // mrcal's optimization_inputs for this model: the base-85 text of the .npz archive mrcal's
  // Python stores (calibrate() makes it), and the camera's index in them. save() writes both, so
  // mrcal's uncertainty, residual and diff tools work on the file. Throws InvalidArgument for
  // text outside base 85's alphabet or a negative index.
  void set_optimization_inputs(std::string base85_npz, int icam_intrinsics = 0);
  bool has_optimization_inputs() const;

  std::string lensmodel_name() const;
  int width_px() const;
  int height_px() const;
  const std::vector<double>& intrinsics() const;
  const std::array<double, 6>& rt_cam_ref() const;
  bool is_splined() const;
  // Can the lens model represent rays at or beyond 90 deg off the optical axis?
  bool supports_rays_behind() const;

  // Projects n camera-frame points (xyz, n x 3 row-major) to pixels (uv, n x 2).
  // status (n entries) may be null. Points without a value get NaN pixels.
  void project(const double* p_cam_xyz, std::size_t n, double* q_uv, PointStatus* status) const;
  // Unprojects n pixels (n x 2) to unit vectors in the camera frame (n x 3).
  void unproject(const double* q_uv, std::size_t n, double* v_cam_xyz, PointStatus* status) const;

  // Convenience overloads.
  std::vector<Eigen::Vector2d> project(const std::vector<Eigen::Vector3d>& p_cam,
                                       std::vector<PointStatus>* status = nullptr) const;
  std::vector<Eigen::Vector3d> unproject(const std::vector<Eigen::Vector2d>& q,
                                         std::vector<PointStatus>* status = nullptr) const;

  // Unprojection round-trip tolerance used to flag kFailed.
  static constexpr double kUnprojectRoundTripTolerance_px = 1e-3;

 private:
  struct Impl;
  explicit CameraModel(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace skyshade::calib
