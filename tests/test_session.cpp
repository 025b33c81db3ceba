// The session's sky half: brackets -> S_i and the sun -> alpha, with the skips and faults of
// a real sequence (an unchanged sky, a damaged bracket, a gap longer than the hold limit,
// timestamps going back, a bracket the measurement refuses).
#include <gtest/gtest.h>

#include <cmath>

#include "skyshade/calib/sun.hpp"
#include "skyshade/error.hpp"
#include "skyshade/sim/sky_simulator.hpp"
#include "skyshade/runtime/session.hpp"
#include "test_runtime_common.hpp"

namespace skyshade::runtime {
using namespace sim;  // the simulators with exact truth the tests check against
namespace {

using Eigen::Vector3d;
constexpr double kDeg = M_PI / 180;
constexpr std::int64_t kSecond = 1'000'000'000;

calib::CameraModel all_sky_lens(int size_px) {
  const double f = size_px / (4 * std::tan(200.0 * kDeg / 4));
  return calib::CameraModel::from_parameters("LENSMODEL_STEREOGRAPHIC", {f, f, (size_px - 1) / 2.0, (size_px - 1) / 2.0},
                                             size_px, size_px);
}

struct Fixture {
  luminance::Dome dome = luminance::Dome::geodesic(3);
  BasisStore store;
  sim::SimulatedCamera camera{all_sky_lens(256)};
  std::vector<double> exposures = {2e-6, 4e-5, 8e-4, 1.6e-2, 3.2e-1};
  Fixture() : store(make_store()) {
    camera.radiometry.black_level_dn = 64;
    camera.radiometry.saturation_dn = 4095;
    camera.radiometry.scale = 1;
  }
  BasisStore make_store() {
    const Scene scene = test::box_scene({-1, -1, 0}, {1, 1, 3}, 6, 0.25);
    BakeOptions o;
    o.samples_per_cell = 4;
    o.threads = 2;
    return BasisStore::from_bytes(serialise_basis(bake(scene, dome, o), Quantisation::u16));
  }
  sim::SkyScene scene(int cie, double elevation_deg) const {
    sim::SkyScene s;
    s.cie_type = cie;
    s.sun_dir_enu = calib::enu_from_azimuth_elevation(200, elevation_deg);
    s.sun_visible = cie >= 7;  // overcast skies have no disc
    return s;
  }
  SkyBracket bracket(const sim::SkyScene& s, std::int64_t t_ns) const {
    SkyBracket b;
    b.t_ns = t_ns;
    b.frames = sim::render_bracket(s, camera, exposures);
    return b;
  }
};

TEST(Session, SkipsWhatIsUnchangedAndHoldsThroughFaults) {
  Fixture fx;
  SessionOptions options;
  options.max_sky_age_s = 30;
  SessionEngine engine(fx.camera.model, Eigen::Matrix3d::Identity(), fx.camera.radiometry, fx.store, options);
  EXPECT_FALSE(engine.has_alpha());

  // 1. A damaged bracket before any good one: nothing to hold.
  SkyBracket damaged;
  damaged.t_ns = 0;
  damaged.complete = false;
  damaged.problem = "frame 3 corrupt";
  SessionFrame f = engine.process(damaged);
  EXPECT_EQ(f.state, SkyState::None);
  EXPECT_NE(f.note.find("frame 3 corrupt"), std::string::npos) << f.note;
  EXPECT_FALSE(engine.has_alpha());

  // 2. Clear sky with the sun: measured and recombined.
  const sim::SkyScene clear = fx.scene(12, 40);
  const SkyBracket first = fx.bracket(clear, 1 * kSecond);
  f = engine.process(first);
  ASSERT_EQ(f.state, SkyState::Measured) << f.note;
  ASSERT_TRUE(engine.has_alpha());
  EXPECT_TRUE(f.sun_visible);
  EXPECT_LT(std::acos(std::clamp(f.sun_dir_enu.dot(clear.sun_dir_enu), -1.0, 1.0)) / kDeg, 0.3);
  // The box's sun shadow lies on the ground, away from the sun (azimuth 200 deg: to the NNE).
  const PlaneImage& ground = engine.alpha()[0];
  const Vector3d away = -clear.sun_dir_enu;
  const double d = 3 / std::tan(40 * kDeg) * 0.6;  // inside the shadow of the 3 m box
  const int col = static_cast<int>((6 + away.x() / std::hypot(away.x(), away.y()) * d) / 0.25);
  const int row = static_cast<int>((6 + away.y() / std::hypot(away.x(), away.y()) * d) / 0.25);
  EXPECT_GT(ground.at(col, row, 1), 0.5) << "texel (" << col << ", " << row << ") should be in the sun's shadow";
  EXPECT_LT(ground.at(0, 0, 1), 0.05) << "a far corner sees the whole sky";

  // 3. The same sky again (new noise): unchanged, recombination skipped.
  SkyBracket again = fx.bracket(clear, 2 * kSecond);
  f = engine.process(again);
  EXPECT_EQ(f.state, SkyState::Unchanged) << "change " << f.sky_change_relative;
  EXPECT_LT(f.sky_change_relative, options.sky_unchanged_relative);
  EXPECT_EQ(f.ms_recombine, 0);

  // 4. A bracket the measurement refuses (a frame of the wrong size): held, with the reason.
  SkyBracket wrong = again;
  wrong.t_ns = 3 * kSecond;
  wrong.frames[2].image = luminance::Image16(100, 100, 3, 500);
  f = engine.process(wrong);
  EXPECT_EQ(f.state, SkyState::Held);
  EXPECT_NE(f.note.find("refused"), std::string::npos) << f.note;
  EXPECT_TRUE(f.sun_visible) << "the held sky's sun";

  // 5. Overcast after a gap longer than the hold limit: the damaged bracket in between is stale.
  damaged.t_ns = 40 * kSecond;
  f = engine.process(damaged);
  EXPECT_EQ(f.state, SkyState::Stale) << f.note;
  f = engine.process(fx.bracket(fx.scene(1, 40), 41 * kSecond));
  EXPECT_EQ(f.state, SkyState::Measured);
  EXPECT_FALSE(f.sun_visible);
  EXPECT_LT(engine.alpha()[0].at(col, row, 1), 0.5) << "no sun: the shadow under an overcast sky is soft";

  // 6. A timestamp going back is counted and said, the bracket still used.
  f = engine.process(fx.bracket(fx.scene(1, 40), 39 * kSecond));
  EXPECT_NE(f.note.find("went back"), std::string::npos);
  EXPECT_EQ(f.state, SkyState::Unchanged);

  const SessionSummary& s = engine.summary();
  EXPECT_EQ(s.brackets, 7u);
  EXPECT_EQ(s.measured, 2u);
  EXPECT_EQ(s.unchanged, 2u);
  EXPECT_EQ(s.held, 1u);
  EXPECT_EQ(s.stale, 1u);
  EXPECT_EQ(s.none, 1u);
  EXPECT_EQ(s.refused, 1u);
  EXPECT_EQ(s.time_went_backwards, 1u);
}

// A plane out of view when its sky came is not recombined; when it comes into view it is, for
// that sky, and ends equal to what recombining it at once gave.
TEST(Session, APlaneOutOfViewIsRecombinedWhenItComesIntoView) {
  Fixture fx;
  SessionEngine all(fx.camera.model, Eigen::Matrix3d::Identity(), fx.camera.radiometry, fx.store);
  SessionEngine view(fx.camera.model, Eigen::Matrix3d::Identity(), fx.camera.radiometry, fx.store);
  const SkyBracket b = fx.bracket(fx.scene(12, 40), 1 * kSecond);
  ASSERT_EQ(all.process(b).state, SkyState::Measured);
  view.set_plane_visible({false});
  const SessionFrame f = view.process(b);
  ASSERT_EQ(f.state, SkyState::Measured);
  EXPECT_EQ(f.recombine.planes_skipped_view, 1u);
  EXPECT_EQ(view.plane_version(0), 0u);  // never made
  EXPECT_EQ(view.refresh_planes({false}), 0.0);  // still out of view: nothing to do
  EXPECT_GT(view.refresh_planes({true}), 0.0);
  EXPECT_EQ(view.plane_version(0), 1u);
  EXPECT_EQ(view.refresh_planes({true}), 0.0);  // current now
  ASSERT_EQ(view.alpha()[0].alpha_unorm16.size(), all.alpha()[0].alpha_unorm16.size());
  for (std::size_t k = 0; k < all.alpha()[0].alpha_unorm16.size(); ++k)
    ASSERT_EQ(view.alpha()[0].alpha_unorm16[k], all.alpha()[0].alpha_unorm16[k]) << k;
  EXPECT_THROW(view.refresh_planes({true, true}), InvalidArgument);
}

TEST(Session, RefusesBadOptionsAndNonFiniteSkies) {
  Fixture fx;
  SessionOptions bad;
  bad.sky_unchanged_relative = std::nan("");
  EXPECT_THROW(SessionEngine(fx.camera.model, Eigen::Matrix3d::Identity(), fx.camera.radiometry, fx.store, bad),
               InvalidArgument);
  bad = {};
  bad.max_sky_age_s = -1;
  EXPECT_THROW(SessionEngine(fx.camera.model, Eigen::Matrix3d::Identity(), fx.camera.radiometry, fx.store, bad),
               InvalidArgument);
  Eigen::Matrix3d not_rotation = Eigen::Matrix3d::Identity() * 2;
  EXPECT_THROW(SessionEngine(fx.camera.model, not_rotation, fx.camera.radiometry, fx.store), InvalidArgument);
  // The measurement's S as the runtime's sky (luminance::sky_of, then recombination's view):
  // negative noise clamped, the sun kept.
  luminance::SkyMeasurement m;
  m.S_rgb.assign(fx.dome.size(), Vector3d(1, -1e-9, 2));
  m.sun.visible = true;
  m.sun.dir_enu = Vector3d(0, 0, 2);
  m.sun.illuminance_lux = 1000;
  const SkyFrame sky = SkyFrame::of(luminance::sky_of(m, fx.dome));
  EXPECT_EQ(sky.S_rgb[0][1], 0);
  EXPECT_NEAR(sky.sun_dir_enu.norm(), 1, 1e-12);
  m.S_rgb[0] = Vector3d(std::nan(""), 0, 0);
  EXPECT_THROW(luminance::sky_of(m, fx.dome), InvalidArgument);
}

}  // namespace
}  // namespace skyshade::runtime
