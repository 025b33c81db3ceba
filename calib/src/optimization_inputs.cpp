// mrcal's optimization_inputs for a skyshade solve, encoded as mrcal's Python encodes them
// (mrcal/cameramodel.py, _serialize_optimization_inputs: np.savez_compressed of the dict, None
// stored as '', then base64.b85encode), with the keys, dtypes and shapes mrcal-calibrate-cameras
// 2.2 writes (checked against its models: float64 arrays, int32 indices and imager sizes, numpy
// bools and floats for the flags and the spacing).
#include <cstdint>
#include <string>
#include <vector>

#include "calibrate_problem.hpp"
#include "npz_writer.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib::detail {

std::string encode_optimization_inputs(const MrcalProblem& p, const std::vector<std::string>& imagepaths,
                                       bool outlier_rejection) {
  const std::size_t nobs = p.observations.size(), nf = p.frames.size();
  const std::size_t W = static_cast<std::size_t>(p.width_n), H = static_cast<std::size_t>(p.height_n);
  if (p.pool.size() != nobs * W * H || imagepaths.size() != nobs)
    throw InvalidArgument("optimization_inputs: " + std::to_string(p.pool.size()) + " points and " +
                          std::to_string(imagepaths.size()) + " image paths for " + std::to_string(nobs) +
                          " observations of a " + std::to_string(W) + " x " + std::to_string(H) + " board");
  std::vector<double> frames;
  for (const auto& f : p.frames)  // frames_rt_toref: the camera is the reference, so rt_cam_board
    for (const double* v : {f.r.xyz, f.t.xyz}) frames.insert(frames.end(), v, v + 3);
  // Outliers and missing points keep weight < 0, as mrcal marks them (x, y of an outlier kept).
  std::vector<double> observations;
  observations.reserve(3 * p.pool.size());
  for (const auto& o : p.pool) observations.insert(observations.end(), {o.x, o.y, o.z});
  std::vector<std::int32_t> indices;
  for (const auto& o : p.observations) indices.insert(indices.end(), {o.iframe, o.icam.intrinsics, o.icam.extrinsics});
  const mrcal_problem_selections_t& s = p.selections;
  const bool warp = s.do_optimize_calobject_warp;
  std::vector<NpzEntry> e;
  e.push_back({"intrinsics", NpyArray::f8(p.intrinsics, {1, p.intrinsics.size()})});
  e.push_back({"extrinsics_rt_fromref", NpyArray::f8({}, {0, 6})});
  e.push_back({"frames_rt_toref", NpyArray::f8(frames, {nf, 6})});
  e.push_back({"points", NpyArray::none()});
  e.push_back({"observations_board", NpyArray::f8(observations, {nobs, H, W, 3})});
  e.push_back({"indices_frame_camintrinsics_camextrinsics", NpyArray::i4(indices, {nobs, 3})});
  e.push_back({"observations_point", NpyArray::none()});
  e.push_back({"indices_point_camintrinsics_camextrinsics", NpyArray::none()});
  e.push_back({"lensmodel", NpyArray::scalar(lensmodel_name(p.lensmodel))});
  e.push_back({"imagersizes", NpyArray::i4({p.imagersize[0], p.imagersize[1]}, {1, 2})});
  e.push_back({"calobject_warp", warp ? NpyArray::f8({p.warp.x2, p.warp.y2}, {2}) : NpyArray::none()});
  e.push_back({"do_optimize_intrinsics_core", NpyArray::scalar(static_cast<bool>(s.do_optimize_intrinsics_core))});
  e.push_back({"do_optimize_intrinsics_distortions",
               NpyArray::scalar(static_cast<bool>(s.do_optimize_intrinsics_distortions))});
  // One camera at the reference has no extrinsics to optimize; mrcal-calibrate-cameras still says
  // true, and mrcal.projection_uncertainty refuses a solve that says false.
  e.push_back({"do_optimize_extrinsics", NpyArray::scalar(true)});
  e.push_back({"do_optimize_frames", NpyArray::scalar(static_cast<bool>(s.do_optimize_frames))});
  e.push_back({"do_optimize_calobject_warp", NpyArray::scalar(warp)});
  e.push_back({"calibration_object_spacing", NpyArray::scalar(p.spacing_m)});
  e.push_back({"do_apply_outlier_rejection", NpyArray::scalar(outlier_rejection)});
  e.push_back({"do_apply_regularization", NpyArray::scalar(static_cast<bool>(s.do_apply_regularization))});
  e.push_back({"verbose", NpyArray::scalar(false)});
  e.push_back({"imagepaths", NpyArray::unicode(imagepaths, {nobs})});
  return base85(npz(e));
}

}  // namespace skyshade::calib::detail
