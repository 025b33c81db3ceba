#pragma once
// Private: one mrcal 2.2 board-calibration problem (one camera at the reference frame), shared by
// calibrate.cpp (the solve) and uncertainty.cpp (the covariance from the solver's Jacobian).
#include <string>
#include <vector>

extern "C" {
#include <mrcal/mrcal.h>
#include <suitesparse/cholmod.h>

// Not in mrcal.h's public part; exported for mrcal's Python wrapper (mrcal-internal.h).
int _mrcal_num_j_nonzero(int Nobservations_board, int Nobservations_point,
                         int calibration_object_width_n, int calibration_object_height_n,
                         int Ncameras_intrinsics, int Ncameras_extrinsics, int Nframes, int Npoints,
                         int Npoints_fixed, const mrcal_observation_board_t* observations_board,
                         const mrcal_observation_point_t* observations_point,
                         mrcal_problem_selections_t problem_selections,
                         const mrcal_lensmodel_t* lensmodel);
}

namespace skyshade::calib::detail {

struct MrcalProblem {
  mrcal_lensmodel_t lensmodel{};
  std::vector<double> intrinsics;
  std::vector<mrcal_pose_t> frames;  // rt_cam_board per observation (frames_toref)
  std::vector<mrcal_observation_board_t> observations;
  std::vector<mrcal_point3_t> pool;  // Nobservations * height_n * width_n, .z = weight (< 0 off)
  mrcal_calobject_warp_t warp{};
  int imagersize[2] = {0, 0};
  int width_n = 0;
  int height_n = 0;
  double spacing_m = 0;
  mrcal_problem_selections_t selections{};
  mrcal_problem_constants_t constants{};

  int nframes() const { return static_cast<int>(frames.size()); }
  int nstate() const;
  int nmeasurements() const;
  int nmeasurements_boards() const;
  int jacobian_nonzeros() const;
  // mrcal_optimizer_callback at the current state: the packed state b (nstate), the measurements
  // x (nmeasurements) and J^T into Jt (allocated with jacobian_nonzeros()). False when mrcal fails.
  bool evaluate(std::vector<double>& b, std::vector<double>& x, cholmod_sparse* Jt) const;
};

// RAII over CHOLMOD's workspace, and over one J^T made with it (nstate x nmeasurements).
class CholmodCommon {
 public:
  CholmodCommon();
  ~CholmodCommon();
  CholmodCommon(const CholmodCommon&) = delete;
  CholmodCommon& operator=(const CholmodCommon&) = delete;
  cholmod_common* get() { return &common_; }

 private:
  cholmod_common common_{};
};

class CholmodJt {
 public:
  CholmodJt(const MrcalProblem& p, CholmodCommon& common);  // m() is null when allocation failed
  ~CholmodJt();
  CholmodJt(const CholmodJt&) = delete;
  CholmodJt& operator=(const CholmodJt&) = delete;
  cholmod_sparse* m() const { return m_; }

 private:
  cholmod_sparse* m_ = nullptr;
  cholmod_common* common_ = nullptr;
};

// The optimization_inputs mrcal's Python keeps in a .cameramodel (mrcal.optimize()'s arguments,
// as mrcal-calibrate-cameras stores them) for the problem at its current state: the base-85 text
// of the .npz archive, to go into the file as b'...'. imagepaths: one per observation (frame).
// outlier_rejection: what a re-solve from these inputs should do (the own solver rejects outliers
// itself and runs mrcal's callback with it off; the cost is the same either way).
std::string encode_optimization_inputs(const MrcalProblem& p, const std::vector<std::string>& imagepaths,
                                       bool outlier_rejection);

mrcal_lensmodel_t parse_lensmodel(const std::string& name);  // throws InvalidArgument
std::string lensmodel_name(const mrcal_lensmodel_t& lensmodel);

}  // namespace skyshade::calib::detail
