#include "skyshade/runtime/session.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <utility>

#include "skyshade/error.hpp"

namespace skyshade::runtime {
namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

struct SkyChange {
  double S_relative = 0;    // largest |dS_i| over the largest S_i
  double sun_relative = 0;  // |dE_sun| over the larger E_sun (1 when it appeared or vanished)
  double sun_deg = 0;       // the sun's move (180 when it appeared or vanished)
};

SkyChange sky_change(const SkyFrame& a, const SkyFrame& b) {
  SkyChange c;
  double largest = 0, change = 0;
  for (std::size_t i = 0; i < a.S_rgb.size(); ++i)
    for (int k = 0; k < 3; ++k) {
      largest = std::max({largest, a.S_rgb[i][k], b.S_rgb[i][k]});
      change = std::max(change, std::abs(a.S_rgb[i][k] - b.S_rgb[i][k]));
    }
  c.S_relative = largest > 0 ? change / largest : (change > 0 ? 1.0 : 0.0);
  if (a.sun_visible != b.sun_visible) {
    c.sun_deg = 180, c.sun_relative = 1;
  } else if (a.sun_visible) {
    c.sun_deg = std::acos(std::clamp(a.sun_dir_enu.dot(b.sun_dir_enu), -1.0, 1.0)) * 180 / M_PI;
    const double E = std::max(a.sun_illuminance_lux, b.sun_illuminance_lux);
    c.sun_relative = E > 0 ? std::abs(a.sun_illuminance_lux - b.sun_illuminance_lux) / E : 0.0;
  }
  return c;
}

}  // namespace

const char* to_string(SkyState state) {
  switch (state) {
    case SkyState::Measured: return "measured";
    case SkyState::Unchanged: return "unchanged";
    case SkyState::Held: return "held";
    case SkyState::Stale: return "stale";
    case SkyState::None: return "none";
  }
  return "?";
}

void SessionOptions::validate() const {
  sky_table.validate();
  recombine.validate();
  auto in_range = [](const char* name, double v, double lo, double hi) {
    if (!(std::isfinite(v) && v >= lo && v <= hi))
      throw InvalidArgument(std::string("session: ") + name + " = " + format_value(v) + " is not in [" +
                            format_value(lo) + ", " + format_value(hi) + "]");
  };
  in_range("sky_unchanged_relative", sky_unchanged_relative, 0, 1);
  in_range("sun_unchanged_relative", sun_unchanged_relative, 0, 1);
  in_range("sun_unchanged_deg", sun_unchanged_deg, 0, 180);
  in_range("max_sky_age_s", max_sky_age_s, 0, 1e9);
}

struct SessionEngine::Impl {
  luminance::SkyTable table;
  Recombiner recombiner;
  luminance::BracketWorkspace workspace;
  std::vector<PlaneImage> alpha;
};

SessionEngine::SessionEngine(const calib::CameraModel& sky_model, const Eigen::Matrix3d& R_enu_skycam,
                             const luminance::RadiometricModel& radiometry, const BasisStore& basis,
                             const SessionOptions& options)
    : radiometry_(radiometry), options_(options) {
  options_.validate();
  radiometry_.validate();
  const luminance::Dome dome = luminance::Dome::from_spec(basis.dome_spec());
  luminance::SkyTable table = luminance::SkyTable::build(sky_model, R_enu_skycam, dome, options_.sky_table);
  RecombineOptions ro = options_.recombine;
  ro.unchanged_relative = 0;  // the engine decides what is unchanged, and counts it
  impl_ = std::make_unique<Impl>(Impl{std::move(table), Recombiner(basis, ro), {}, {}});
}

SessionEngine::~SessionEngine() = default;
SessionEngine::SessionEngine(SessionEngine&&) noexcept = default;

const std::vector<PlaneImage>& SessionEngine::alpha() const { return impl_->alpha; }
const luminance::SkyTable& SessionEngine::table() const { return impl_->table; }
void SessionEngine::set_plane_visible(std::vector<bool> visible) {
  impl_->recombiner.set_plane_visible(visible);
  visible_ = std::move(visible);
}

double SessionEngine::refresh_planes(const std::vector<bool>& visible) {
  if (!has_alpha_) return 0;
  if (!visible.empty() && visible.size() != fresh_.size())
    throw InvalidArgument("refresh_planes: " + std::to_string(visible.size()) + " flags for " + std::to_string(fresh_.size()) + " planes");
  std::vector<bool> needed(fresh_.size(), false);
  bool any = false;
  for (std::size_t j = 0; j < fresh_.size(); ++j) {
    needed[j] = (visible.empty() || visible[j]) && !fresh_[j];
    any = any || needed[j];
  }
  if (!any) return 0;
  const auto t0 = std::chrono::steady_clock::now();
  impl_->recombiner.set_plane_visible(needed);
  impl_->alpha = impl_->recombiner.run(sky_);
  impl_->recombiner.set_plane_visible(visible_);
  for (std::size_t j = 0; j < fresh_.size(); ++j)
    if (needed[j]) fresh_[j] = true, ++plane_version_[j];
  const double ms = ms_since(t0);
  summary_.ms_recombine_total += ms;
  return ms;
}

SessionFrame SessionEngine::process(const SkyBracket& bracket) {
  SessionFrame out;
  out.t_ns = bracket.t_ns;
  ++summary_.brackets;
  if (have_last_t_ && bracket.t_ns < last_t_ns_) {
    ++summary_.time_went_backwards;
    out.note = "timestamp went back " + format_value(static_cast<double>(last_t_ns_ - bracket.t_ns) * 1e-6) + " ms; ";
  }
  have_last_t_ = true;
  last_t_ns_ = std::max(last_t_ns_, bracket.t_ns);

  auto hold = [&](const std::string& why) {
    out.note += why;
    if (!has_sky_) {
      out.state = SkyState::None;
      ++summary_.none;
      return out;
    }
    const double age_s = static_cast<double>(bracket.t_ns - last_good_t_ns_) * 1e-9;
    out.state = age_s > options_.max_sky_age_s ? SkyState::Stale : SkyState::Held;
    ++(out.state == SkyState::Stale ? summary_.stale : summary_.held);
    out.note += "; holding the sky of " + format_value(age_s) + " s ago";
    out.sun_visible = sky_.sun_visible, out.sun_dir_enu = sky_.sun_dir_enu;
    out.sun_illuminance_lux = sky_.sun_illuminance_lux;
    out.horizontal_illuminance_lux = measurement_.horizontal_illuminance_lux;
    return out;
  };
  if (!bracket.complete) return hold("incomplete bracket: " + (bracket.problem.empty() ? "?" : bracket.problem));
  if (bracket.frames.empty()) return hold("empty bracket");

  auto t0 = std::chrono::steady_clock::now();
  luminance::SkyMeasurement m;
  luminance::Sky measured;
  SkyFrame sky;
  try {
    m = luminance::measure_sky_bracket(impl_->table, bracket.frames, radiometry_, options_.measure, &impl_->workspace);
    measured = luminance::sky_of(m, impl_->table.dome());
    sky = SkyFrame::of(measured);
  } catch (const Error& e) {
    ++summary_.refused;
    out.ms_sky = ms_since(t0);
    summary_.ms_sky_total += out.ms_sky;
    return hold(std::string("bracket refused: ") + e.what());
  }
  out.ms_sky = ms_since(t0);
  summary_.ms_sky_total += out.ms_sky;
  out.sun_visible = m.sun.visible, out.sun_dir_enu = m.sun.dir_enu, out.sun_illuminance_lux = m.sun.illuminance_lux;
  out.horizontal_illuminance_lux = m.horizontal_illuminance_lux;
  last_good_t_ns_ = bracket.t_ns;

  if (has_alpha_) {
    const SkyChange c = sky_change(sky, sky_);
    out.sky_change_relative = c.S_relative;
    out.sun_change_relative = c.sun_relative;
    out.sun_change_deg = c.sun_deg;
    if (c.S_relative < options_.sky_unchanged_relative && c.sun_relative < options_.sun_unchanged_relative &&
        c.sun_deg < options_.sun_unchanged_deg) {
      out.state = SkyState::Unchanged;
      ++summary_.unchanged;
      measurement_ = std::move(m);  // the sky is kept as the one alpha was made from
      return out;
    }
  }
  t0 = std::chrono::steady_clock::now();
  impl_->alpha = impl_->recombiner.run(sky);
  out.ms_recombine = ms_since(t0);
  summary_.ms_recombine_total += out.ms_recombine;
  out.recombine = impl_->recombiner.stats();
  out.state = SkyState::Measured;
  ++summary_.measured;
  fresh_.assign(impl_->alpha.size(), false);
  plane_version_.resize(impl_->alpha.size(), 0);
  for (std::size_t j = 0; j < fresh_.size(); ++j)
    if (visible_.empty() || visible_[j]) fresh_[j] = true, ++plane_version_[j];
  ++sky_version_;
  sky_ = std::move(sky);
  measured_sky_ = std::move(measured);
  measurement_ = std::move(m);
  has_sky_ = has_alpha_ = true;
  return out;
}

}  // namespace skyshade::runtime
