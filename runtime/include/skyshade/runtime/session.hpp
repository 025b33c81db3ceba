#pragma once
// The per-frame sky half of a session (docs/SESSION.md): a sky bracket -> S_i and the sun
// (luminance) -> alpha per shadowing plane (recombination), with what a frame does not need
// skipped and what went wrong said. The caller feeds brackets in time order, from a live camera
// or a recording; the HMD side (pose, shading, compositing) consumes alpha().
//
// Per bracket, one of:
//   measured   the bracket was measured and the planes recombined;
//   unchanged  measured, but S_i and the sun moved less than sky_unchanged_relative: the last
//              alpha is kept (recombination skipped);
//   held       the bracket is missing or damaged: the last sky and alpha are kept, flagged;
//   stale      as held, but the last good sky is older than max_sky_age_s;
//   none       no good sky yet: no alpha.
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/luminance/sky.hpp"
#include "skyshade/luminance/sky_cells.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/recombine.hpp"

namespace skyshade::runtime {

struct SessionOptions {
  luminance::SkyTableOptions sky_table;           // stride, CFA, sky mask
  luminance::BracketMeasureOptions measure;       // merge, sun detection, threads
  RecombineOptions recombine;                     // skips of negligible cells, planes in view
  // Skip recombination when every S_i changed by less than sky_unchanged_relative of the largest
  // S_i, the sun's illuminance by less than sun_unchanged_relative of itself, and its direction
  // by less than sun_unchanged_deg. The defaults sit above the measurement's own frame-to-frame
  // noise (S_i 0.1-0.5 %, a 2 px sun's illuminance 2 %) and bound what a skip can cost.
  double sky_unchanged_relative = 0.01;
  double sun_unchanged_relative = 0.03;
  double sun_unchanged_deg = 0.05;
  double max_sky_age_s = 120;  // a held sky older than this is flagged stale
  void validate() const;       // InvalidArgument naming the field
};

enum class SkyState : std::uint8_t { Measured, Unchanged, Held, Stale, None };
const char* to_string(SkyState state);

// One sky bracket as the session receives it. A bracket the source could not complete (a frame
// lost, corrupt or of the wrong exposure) comes with complete = false and the reason.
struct SkyBracket {
  std::int64_t t_ns = 0;  // wall clock of the bracket (its first frame), UTC ns
  std::vector<luminance::BracketFrame> frames;
  bool complete = true;
  std::string problem;
};

struct SessionFrame {
  std::int64_t t_ns = 0;
  SkyState state = SkyState::None;
  std::string note;           // why held / stale / refused, timestamps going backwards, ...
  bool sun_visible = false;
  Eigen::Vector3d sun_dir_enu = Eigen::Vector3d::UnitZ();
  double sun_illuminance_lux = 0;
  double horizontal_illuminance_lux = 0;
  double sky_change_relative = 0;  // largest S_i change against the sky alpha was made from
  double sun_change_relative = 0;  // the sun's illuminance change, relative (1 when it appeared)
  double sun_change_deg = 0;       // the sun's move (180 when it appeared or vanished)
  double ms_sky = 0, ms_recombine = 0;
  RecombineStats recombine;        // of this frame's recombination (zeros when skipped)
};

struct SessionSummary {
  std::uint64_t brackets = 0, measured = 0, unchanged = 0, held = 0, stale = 0, none = 0;
  std::uint64_t refused = 0;            // brackets the measurement refused (bad input): held
  std::uint64_t time_went_backwards = 0;
  double ms_sky_total = 0, ms_recombine_total = 0;
};

class SessionEngine {
 public:
  // Builds the sky table for the sky camera's pose (once) and the recombiner over the basis
  // (kept by reference). Throws InvalidArgument (options, a dome that is not the basis's).
  SessionEngine(const calib::CameraModel& sky_model, const Eigen::Matrix3d& R_enu_skycam,
                const luminance::RadiometricModel& radiometry, const BasisStore& basis,
                const SessionOptions& options = {});
  ~SessionEngine();
  SessionEngine(SessionEngine&&) noexcept;

  // Never throws for bad data in the bracket (that is a held frame, said in the note); throws
  // only for programming errors in the engine's own state.
  SessionFrame process(const SkyBracket& bracket);

  bool has_alpha() const { return has_alpha_; }
  const std::vector<PlaneImage>& alpha() const;        // the planes' alpha, the last good sky's
  const SkyFrame& sky() const { return sky_; }         // the sky alpha was made from
  // The same sky as the luminance module's value (cells, SH9, the sun, horizontal illuminance):
  // what shading is lit by, so that the model and the shadows see one sky.
  const luminance::Sky& measured_sky() const { return measured_sky_; }
  // The latest measured bracket in full (it may differ from sky() by less than the unchanged
  // threshold, or be older when held).
  const luminance::SkyMeasurement& measurement() const { return measurement_; }
  const SessionSummary& summary() const { return summary_; }
  const luminance::SkyTable& table() const;
  // Planes the view shows (empty: all). Later recombinations skip the others; their alpha is
  // then stale, and refresh_planes makes it current when they come into view.
  void set_plane_visible(std::vector<bool> visible);
  // Recombines the planes that are visible but whose alpha was not made from sky() (they were
  // out of view when it was measured). Returns the ms spent (0 when none was needed).
  double refresh_planes(const std::vector<bool>& visible);
  // Bumped each time plane j's alpha changes (to upload only what changed).
  std::uint64_t plane_version(std::size_t plane) const { return plane < plane_version_.size() ? plane_version_[plane] : 0; }
  // Bumped each time sky() changes (a measured, recombined bracket).
  std::uint64_t sky_version() const { return sky_version_; }

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  luminance::RadiometricModel radiometry_;
  SessionOptions options_;
  SessionSummary summary_;
  SkyFrame sky_;
  luminance::Sky measured_sky_;
  luminance::SkyMeasurement measurement_;
  bool has_sky_ = false, has_alpha_ = false;
  std::int64_t last_good_t_ns_ = 0, last_t_ns_ = 0;
  bool have_last_t_ = false;
  std::vector<bool> visible_;         // set_plane_visible's flags (empty: all)
  std::vector<bool> fresh_;           // per plane: alpha made from sky_
  std::vector<std::uint64_t> plane_version_;
  std::uint64_t sky_version_ = 0;
};

}  // namespace skyshade::runtime
