// The calibration solve against synthetic truth, and every degenerate input it must refuse or
// diagnose (never a silently bad model).
#include <algorithm>
#include <cmath>
#include <random>
#include <string>

#include <gtest/gtest.h>

#include "skyshade/calib/calib_report.hpp"
#include "skyshade/calib/calibrate.hpp"
#include "skyshade/calib/corners_vnl.hpp"
#include "skyshade/calib/cross_validate.hpp"
#include "skyshade/error.hpp"
#include "test_calibrate_synthetic.hpp"

namespace skyshade::calib {
namespace {

const std::string kFixtures = SKYSHADE_FIXTURES_DIR;

// A lean truth: a stereographic-like lens with mild distortion (OPENCV4 over 100 deg), 800x600.
CameraModel lean_truth() {
  return CameraModel::from_parameters("LENSMODEL_OPENCV4", {420.0, 421.5, 401.25, 297.5, -0.08, 0.012, 0.0004, -0.0003},
                                      800, 600);
}

CalibrateOptions options_for(const CameraModel& truth, const synthetic::SceneOptions& so,
                             const std::string& lensmodel) {
  CalibrateOptions o;
  o.lensmodel = lensmodel;
  o.imager_width_px = truth.width_px();
  o.imager_height_px = truth.height_px();
  o.object_width_n = so.width_n;
  o.object_height_n = so.height_n;
  o.object_spacing_m = so.spacing_m;
  o.focal_px = truth.intrinsics()[0];
  o.uncertainty_grid_nx = 12;
  return o;
}

synthetic::SceneOptions lean_scene() {
  synthetic::SceneOptions so;
  so.nviews = 100;
  so.width_n = 10;
  so.height_n = 8;
  so.spacing_m = 0.04;
  so.max_off_axis_deg = 40;
  so.max_tilt_deg = 60;
  so.range_min_m = 0.25;
  so.range_max_m = 0.8;
  return so;
}

TEST(Calibrate, RecoversALeanModelWithinATenthOfAPixel) {
  const CameraModel truth = lean_truth();
  const auto so = lean_scene();
  const auto scene = synthetic::make_scene(truth, so);
  ASSERT_EQ(scene.views.size(), 100u);
  const auto r = calibrate(scene.views, options_for(truth, so, "LENSMODEL_OPENCV4"));
  EXPECT_TRUE(r.ok) << (r.problems.empty() ? "" : r.problems[0]);
  // 0.3 px per coordinate, less the fitted degrees of freedom.
  EXPECT_NEAR(r.rms_px, 0.3, 0.02);
  const auto d = synthetic::model_difference(truth, *r.model, scene.views, 30, true);
  EXPECT_LE(d.median_px, 0.1) << "p95 " << d.p95_px;
  EXPECT_LE(d.p95_px, 0.25) << "median " << d.median_px;
  EXPECT_GT(d.npoints, 100);
  // The residuals are the projections' minus the observations' (the solve's own measure).
  ASSERT_FALSE(r.residuals.empty());
  EXPECT_EQ(r.nobservations, static_cast<int>(r.residuals.size()));
  EXPECT_TRUE(r.uncertainty.ok) << r.uncertainty.failure;
  EXPECT_GT(r.uncertainty.centre_px, 0.0);
  EXPECT_LT(r.uncertainty.centre_px, 0.1);
  // The predicted uncertainty is of the size of the actual error.
  EXPECT_GT(r.uncertainty.worst_px, 0.5 * d.median_px);
}

// The model carries mrcal's optimization_inputs (what they hold: tests/mrcal_tools_crosscheck.py).
TEST(Calibrate, TheModelCarriesMrcalsOptimizationInputs) {
  const CameraModel truth = lean_truth();
  auto so = lean_scene();
  so.nviews = 20;
  const auto scene = synthetic::make_scene(truth, so);
  auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  o.compute_uncertainty = false;
  const auto r = calibrate(scene.views, o);
  ASSERT_TRUE(r.model);
  EXPECT_TRUE(r.model->has_optimization_inputs());
}

// Two halves of a good capture differ by about what their uncertainties predict (mrcal's
// cross-validation: more means a model that cannot fit, or errors that are not noise).
TEST(CrossValidate, HalvesOfAGoodCaptureDifferByWhatTheirUncertaintiesPredict) {
  const CameraModel truth = lean_truth();
  const auto so = lean_scene();
  const auto scene = synthetic::make_scene(truth, so);
  CrossValidationOptions cvo;
  cvo.grid_nx = 20;
  const auto run = cross_validate(scene.views, options_for(truth, so, "LENSMODEL_OPENCV4"), cvo);
  const CrossValidation& cv = run.summary;
  ASSERT_TRUE(cv.ok) << cv.failure;
  EXPECT_TRUE(cv.weighted_by_uncertainty);
  EXPECT_EQ(cv.halves[0].nviews_used, 50);
  EXPECT_EQ(cv.halves[1].nviews_used, 50);
  EXPECT_EQ(cv.nx, 20);
  EXPECT_EQ(cv.ny, 15);  // mrcal's rounding of 20 * 600 / 800
  EXPECT_DOUBLE_EQ(cv.u_px.back(), 799.0);
  EXPECT_GT(cv.nobserved, 100);
  EXPECT_GT(cv.median_px, 0.0);
  EXPECT_LT(cv.median_px, 2 * cv.expected_median_px) << "expected " << cv.expected_median_px;
  EXPECT_GT(cv.median_px, 0.25 * cv.expected_median_px) << "expected " << cv.expected_median_px;
  EXPECT_LE(cv.median_px, cv.p95_px);
  EXPECT_LE(cv.p95_px, cv.max_px);
  for (const auto& h : run.halves) EXPECT_TRUE(h.model->has_optimization_inputs());
  // The report shows it (text, JSON, plot).
  CalibrationResult r = run.halves[0];
  r.cross_validation = cv;
  const std::string json = calibration_json(r);
  EXPECT_NE(json.find("\"cross_validation\""), std::string::npos);
  const Verdict v = calibration_verdict(r);
  EXPECT_TRUE(std::any_of(v.findings.begin(), v.findings.end(),
                          [](const std::string& f) { return f.find("cross-validation") != std::string::npos; }));
}

TEST(CrossValidate, AHalfWithTooFewViewsIsRefusedByName) {
  const CameraModel truth = lean_truth();
  auto so = lean_scene();
  so.nviews = 8;
  const auto scene = synthetic::make_scene(truth, so);
  try {
    cross_validate(scene.views, options_for(truth, so, "LENSMODEL_OPENCV4"));
    ADD_FAILURE() << "4 views a half were accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("cross-validation half 1 of 2 (4 views)"), std::string::npos) << e.what();
  }
  CrossValidationOptions bad;
  bad.grid_nx = 1;
  EXPECT_THROW(cross_validate(scene.views, options_for(truth, so, "LENSMODEL_OPENCV4"), bad), InvalidArgument);
}

CameraModel fisheye_truth() {
  return CameraModel::load(kFixtures + "/camera-models/fisheye200-splined.cameramodel");
}

// Views of a 10x10 board all over the 200-degree fisheye, 0.3-0.9 m, tilted up to 60 degrees.
synthetic::SceneOptions fisheye_scene(int nviews) {
  synthetic::SceneOptions so;
  so.nviews = nviews;
  so.max_off_axis_deg = 95;
  so.range_min_m = 0.3;
  so.range_max_m = 0.9;
  so.max_tilt_deg = 60;
  return so;
}

TEST(Calibrate, RecoversTheSplinedFisheyeWithinATenthOfAPixel) {
  const CameraModel truth = fisheye_truth();
  const auto so = fisheye_scene(200);
  const auto scene = synthetic::make_scene(truth, so);
  ASSERT_EQ(scene.views.size(), 200u);
  auto o = options_for(truth, so, truth.lensmodel_name());
  o.compute_uncertainty = false;
  const auto r = calibrate(scene.views, o);
  EXPECT_TRUE(r.ok) << (r.problems.empty() ? "" : r.problems[0]);
  const auto d = synthetic::model_difference(truth, *r.model, scene.views, 40, true);
  EXPECT_LE(d.median_px, 0.1) << "p95 " << d.p95_px;
  EXPECT_LE(d.p95_px, 0.35) << "median " << d.median_px;
  EXPECT_NEAR(r.rms_px, 0.3, 0.02);
}

// skyshade's own LM (the default final solver) against mrcal_optimize on the same staged problem:
// the same minimum, the same outliers. Gross errors on a few points make the outlier passes run.
TEST(Calibrate, OwnSolverReachesMrcalOptimizesMinimumAndOutliers) {
  const CameraModel truth = fisheye_truth();
  const auto so = fisheye_scene(80);
  auto scene = synthetic::make_scene(truth, so);
  std::mt19937 rng(11);
  int corrupted = 0;
  for (std::size_t v = 0; v < scene.views.size(); v += 7)
    for (std::size_t i = 3; i < scene.views[v].points.size(); i += 37)
      if (scene.views[v].points[i].z() > 0) {
        scene.views[v].points[i].x() += std::uniform_real_distribution<double>(4, 8)(rng);
        ++corrupted;
      }
  ASSERT_GT(corrupted, 10);
  auto o = options_for(truth, so, truth.lensmodel_name());
  o.compute_uncertainty = false;
  o.solver = CalibrateSolver::kMrcal;
  const auto ref = calibrate(scene.views, o);
  o.solver = CalibrateSolver::kSkyshade;
  const auto own = calibrate(scene.views, o);
  ASSERT_TRUE(ref.ok) << (ref.problems.empty() ? "" : ref.problems[0]);
  ASSERT_TRUE(own.ok) << (own.problems.empty() ? "" : own.problems[0]);
  EXPECT_EQ(ref.stages.back().solver, "mrcal");
  EXPECT_EQ(own.stages.back().solver, "skyshade");
  EXPECT_GT(own.stages.back().iterations, 0);
  // Splined: the core held first (where the corrupted points are rejected, then re-solved), then
  // freed.
  ASSERT_GE(own.stages.size(), 2u);
  const StageResult& held = own.stages[own.stages.size() - 2];
  EXPECT_NE(held.name.find("(core held)"), std::string::npos) << held.name;
  EXPECT_GE(held.passes, 2);
  // Every corrupted point rejected by both; the sets agree but for points at the threshold.
  EXPECT_GE(own.noutliers, corrupted);
  EXPECT_NEAR(own.noutliers, ref.noutliers, 2);
  EXPECT_NEAR(own.rms_px, ref.rms_px, 2e-3);
  EXPECT_NEAR(own.stages.back().rms_px, ref.stages.back().rms_px, 2e-3);
  // The two models project alike far below the noise (0.3 px) and the error to the truth.
  const auto between = synthetic::model_difference(ref.model.value(), own.model.value(), scene.views, 40, true);
  EXPECT_LE(between.median_px, 0.005) << "p95 " << between.p95_px;
  EXPECT_LE(between.p95_px, 0.02) << "median " << between.median_px;
  // ... and both are the model 80 views allow (200 views reach 0.1 px: the test above).
  const auto to_truth = synthetic::model_difference(truth, own.model.value(), scene.views, 40, true);
  EXPECT_LE(to_truth.median_px, 0.3) << "p95 " << to_truth.p95_px;
}

// The real fisheye set (186 views, mrcal's own data) solved end to end with the default solver:
// no worse than mrcal-calibrate-cameras on the same file (0.37646 px by mrcal's statistic, 308
// points rejected, run here: docs/BENCHMARKS.md "Calibration solve"), with a similar share of
// rejected points.
TEST(Calibrate, RealFigueroaSetIsNoWorseThanThePeer) {
  const CornersVnl corners =
      read_corners_vnl(std::string(SKYSHADE_EXTERNAL_DIR) + "/mrcal-figueroa/cam0-corners.vnl");
  CalibrateOptions o;
  o.lensmodel = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170";
  o.imager_width_px = 6016;
  o.imager_height_px = 4016;
  o.object_width_n = 10;
  o.object_spacing_m = 0.077;
  o.focal_px = 1641;
  o.compute_uncertainty = false;
  const auto r = calibrate(corners.views, o);
  EXPECT_TRUE(r.ok) << (r.problems.empty() ? "" : r.problems[0]);
  EXPECT_EQ(r.stages.back().solver, "skyshade");
  EXPECT_LE(r.stages.back().rms_px, 0.37646);
  EXPECT_GT(r.noutliers, 0.01 * r.nobservations);
  EXPECT_LT(r.noutliers, 0.025 * r.nobservations);
  const CameraModel published = CameraModel::load(kFixtures + "/camera-models/figueroa-splined.cameramodel");
  const auto d = synthetic::model_difference(published, r.model.value(), corners.views, 60, true);
  // mrcal's published model of this set came from another run (its RMS 0.367 px, FACTS.md): the
  // peer run here is 0.46 px from it at the median, skyshade 0.55 px (bench_calibrate).
  EXPECT_LT(d.median_px, 0.75) << "p95 " << d.p95_px;
}

// ---- The technician's verdict, on results made by hand (each finding on its own).

CalibrationResult result_with_points(const std::vector<Eigen::Vector2d>& points) {
  CalibrationResult r;
  r.ok = true;
  r.rms_px = 0.3;
  r.options.imager_width_px = 1000;
  r.options.imager_height_px = 800;
  r.options.compute_uncertainty = false;
  r.views.resize(2);
  for (int v = 0; v < 2; ++v) {
    r.views[static_cast<std::size_t>(v)].used = true;
    r.views[static_cast<std::size_t>(v)].image = v == 0 ? "a.png" : "b.png";
    r.views[static_cast<std::size_t>(v)].rms_px = 0.3;
  }
  for (const auto& q : points) {
    PointResidual pr;
    pr.x_px = q.x();
    pr.y_px = q.y();
    r.residuals.push_back(pr);
  }
  return r;
}

bool has(const std::vector<std::string>& lines, const std::string& words) {
  return std::any_of(lines.begin(), lines.end(), [&](const std::string& l) { return l.find(words) != std::string::npos; });
}

TEST(CalibrateReport, VerdictNamesMissingEdgesOutlierViewsAndAFailedUncertainty) {
  // Corners only in the middle: no edge seen, not a model to trust.
  const auto centre = result_with_points({{500, 400}, {400, 300}, {600, 500}});
  const Verdict v = calibration_verdict(centre);
  EXPECT_FALSE(v.good);
  EXPECT_TRUE(has(v.findings, "no observations within 15 % of the image edge")) << v.findings.front();
  EXPECT_TRUE(has(v.next_steps, "capture views with the board near the edges"));
  // Everything but the left edge: named, the model still usable.
  auto right_only = result_with_points({{500, 400}, {990, 400}, {500, 10}, {500, 790}});
  const Verdict vl = calibration_verdict(right_only);
  EXPECT_TRUE(vl.good);
  EXPECT_TRUE(has(vl.findings, "no observations within 15 % of the left edge"));
  EXPECT_TRUE(has(vl.next_steps, "capture views near the left edge"));
  // A view 10x worse than the whole: named by index and image.
  right_only.views[1].rms_px = 3.0;
  EXPECT_TRUE(has(calibration_verdict(right_only).findings, "view 1 ('b.png') is an outlier"));
  // A failed factorisation is reported, never silent, and the model stays.
  right_only.options.compute_uncertainty = true;
  right_only.uncertainty.ok = false;
  right_only.uncertainty.failure = "the factorisation of J^T J failed";
  EXPECT_TRUE(has(calibration_verdict(right_only).findings,
                  "projection uncertainty not computed: the factorisation of J^T J failed"));
  // A result the gate refused: its problems lead, and the next step says not to use it.
  right_only.ok = false;
  right_only.problems.push_back("the final solve did not converge in 2 steps per pass");
  const Verdict vbad = calibration_verdict(right_only);
  EXPECT_FALSE(vbad.good);
  EXPECT_EQ(vbad.findings.front(), right_only.problems.front());
  EXPECT_TRUE(has(vbad.next_steps, "do not use this model"));
}

// ---- Stress: each a refusal naming the problem, or a diagnosis.

void expect_refusal(const std::vector<ViewCorners>& views, const CalibrateOptions& o, const std::string& words) {
  try {
    calibrate(views, o);
    FAIL() << "accepted; expected a refusal mentioning '" << words << "'";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find(words), std::string::npos) << e.what();
  }
}

TEST(CalibrateStress, TooFewViewsAndASingleViewAreRefused) {
  const CameraModel truth = lean_truth();
  auto so = lean_scene();
  so.nviews = 3;
  const auto scene = synthetic::make_scene(truth, so);
  const auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  expect_refusal(scene.views, o, "usable views");
  expect_refusal({scene.views[0]}, o, "usable views");
  expect_refusal({}, o, "usable views");
}

TEST(CalibrateStress, AllFrontalViewsAreDiagnosed) {
  const CameraModel truth = lean_truth();
  auto so = lean_scene();
  so.max_tilt_deg = 2;
  so.max_off_axis_deg = 3;
  const auto scene = synthetic::make_scene(truth, so);
  auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  o.compute_uncertainty = false;
  const auto r = calibrate(scene.views, o);
  bool found = false;
  for (const auto& n : r.notes) found |= n.find("frontal") != std::string::npos;
  EXPECT_TRUE(found);
}

TEST(CalibrateStress, OneDistanceOnlyIsDiagnosed) {
  const CameraModel truth = lean_truth();
  auto so = lean_scene();
  so.range_min_m = so.range_max_m = 0.7;
  const auto scene = synthetic::make_scene(truth, so);
  auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  o.compute_uncertainty = false;
  const auto r = calibrate(scene.views, o);
  bool found = false;
  for (const auto& n : r.notes) found |= n.find("same distance") != std::string::npos;
  EXPECT_TRUE(found);
}

TEST(CalibrateStress, WrongSpacingScalesTheDistancesOnlyAndIsReported) {
  // One camera cannot observe the board's scale: intrinsics are the same, distances scale, and
  // the report states the distances the spacing implies.
  const CameraModel truth = lean_truth();
  const auto so = lean_scene();
  const auto scene = synthetic::make_scene(truth, so);
  auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  o.compute_uncertainty = false;
  const auto good = calibrate(scene.views, o);
  o.object_spacing_m *= 3;
  const auto wrong = calibrate(scene.views, o);
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(good.model->intrinsics()[i], wrong.model->intrinsics()[i], 0.05);
  EXPECT_NEAR(wrong.views[0].range_m / good.views[0].range_m, 3.0, 1e-3);
  bool found = false;
  for (const auto& n : wrong.notes) found |= n.find("spacing") != std::string::npos;
  EXPECT_TRUE(found);
}

TEST(CalibrateStress, SwappedWidthAndHeightAreRefused) {
  const CameraModel truth = lean_truth();
  const auto so = lean_scene();  // 9 x 7
  const auto scene = synthetic::make_scene(truth, so);
  auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  std::swap(o.object_width_n, o.object_height_n);
  expect_refusal(scene.views, o, "swapped");
}

TEST(CalibrateStress, MirroredViewsAreDroppedWithAReason) {
  const CameraModel truth = lean_truth();
  const auto so = lean_scene();
  auto scene = synthetic::make_scene(truth, so);
  // Mirror two views: reverse each row's point order (what a mirrored image gives).
  for (int v : {3, 7}) {
    auto& pts = scene.views[v].points;
    for (int row = 0; row < so.height_n; ++row)
      std::reverse(pts.begin() + row * so.width_n, pts.begin() + (row + 1) * so.width_n);
  }
  auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  o.compute_uncertainty = false;
  const auto r = calibrate(scene.views, o);
  EXPECT_FALSE(r.views[3].used);
  EXPECT_FALSE(r.views[7].used);
  EXPECT_NE(r.views[3].reason.find("behind"), std::string::npos) << r.views[3].reason;
  EXPECT_TRUE(r.views[4].used);
  EXPECT_TRUE(r.ok);
  // All views mirrored: nothing usable is left.
  for (auto& v : scene.views)
    for (int row = 0; row < so.height_n; ++row)
      std::reverse(v.points.begin() + row * so.width_n, v.points.begin() + (row + 1) * so.width_n);
  for (int v : {3, 7}) {
    auto& pts = scene.views[v].points;
    for (int row = 0; row < so.height_n; ++row)
      std::reverse(pts.begin() + row * so.width_n, pts.begin() + (row + 1) * so.width_n);
  }
  expect_refusal(scene.views, o, "usable views");
}

TEST(CalibrateStress, DuplicatedImagesAreDropped) {
  const CameraModel truth = lean_truth();
  const auto so = lean_scene();
  auto scene = synthetic::make_scene(truth, so);
  scene.views.push_back(scene.views[2]);                   // same name, same corners
  scene.views.push_back(scene.views[5]);
  scene.views.back().image = "copy-of-5.png";              // other name, same corners
  auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  o.compute_uncertainty = false;
  const auto r = calibrate(scene.views, o);
  EXPECT_FALSE(r.views[100].used);
  EXPECT_FALSE(r.views[101].used);
  EXPECT_NE(r.views[101].reason.find("duplicate"), std::string::npos);
  EXPECT_EQ(r.nviews_used, 100);
}

TEST(CalibrateStress, NonFiniteOrOutOfImageCornersAreRefusedByName) {
  const CameraModel truth = lean_truth();
  const auto so = lean_scene();
  auto scene = synthetic::make_scene(truth, so);
  const auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  auto bad = scene.views;
  bad[4].points[10] = Eigen::Vector3d(NAN, 3, 1);
  expect_refusal(bad, o, "not finite");
  bad = scene.views;
  bad[4].points[10] = Eigen::Vector3d(5000, 3, 1);
  expect_refusal(bad, o, "outside the 800x600 imager");
  bad = scene.views;
  bad[4].points[10] = Eigen::Vector3d(1, 3, INFINITY);
  expect_refusal(bad, o, "non-finite weight");
  bad = scene.views;
  bad[4].points.pop_back();
  expect_refusal(bad, o, "points");
}

TEST(CalibrateStress, ASolveThatCannotFitIsMarkedNotOk) {
  // Corners scrambled within each view: no lens fits; the result says so (never ok).
  const CameraModel truth = lean_truth();
  const auto so = lean_scene();
  auto scene = synthetic::make_scene(truth, so);
  std::mt19937 rng(3);
  for (auto& v : scene.views)
    for (auto& p : v.points)
      if (p.z() > 0) p.head<2>() += Eigen::Vector2d(std::uniform_real_distribution<double>(-15, 15)(rng),
                                                    std::uniform_real_distribution<double>(-15, 15)(rng));
  auto o = options_for(truth, so, "LENSMODEL_OPENCV4");
  o.compute_uncertainty = false;
  try {
    const auto r = calibrate(scene.views, o);
    EXPECT_FALSE(r.ok);
    EXPECT_FALSE(r.problems.empty());
  } catch (const InvalidArgument& e) {
    SUCCEED() << e.what();
  }
}

// A lens model too lean for a 200-degree fisheye fits the centre and rejects the edge: the RMS
// over the inliers looks fine (0.47 px) while the model is 5 px off at the median, 21 px at p95.
// The gate sees the outliers piling up at the edge and refuses it, naming the cure; the splined
// model on the same views passes.
TEST(CalibrateStress, ALeanModelThatRejectsTheEdgeIsMarkedNotOk) {
  const CameraModel truth = CameraModel::load(kFixtures + "/camera-models/fisheye200-splined.cameramodel");
  synthetic::SceneOptions so;
  so.nviews = 60;
  so.max_off_axis_deg = 95;
  const auto scene = synthetic::make_scene(truth, so);
  auto o = options_for(truth, so, "LENSMODEL_STEREOGRAPHIC");
  o.compute_uncertainty = false;
  o.focal_px = 0;
  o.seed_fov_deg = 200;
  const auto lean = calibrate(scene.views, o);
  EXPECT_LT(lean.rms_px, o.max_rms_px);  // what the RMS alone would have let through
  EXPECT_FALSE(lean.ok);
  ASSERT_FALSE(lean.problems.empty());
  EXPECT_NE(lean.problems.back().find("cannot fit the edge"), std::string::npos) << lean.problems.back();
  EXPECT_NE(lean.problems.back().find("LENSMODEL_SPLINED_STEREOGRAPHIC"), std::string::npos);
  const auto d = synthetic::model_difference(truth, *lean.model, scene.views, 40, true);
  EXPECT_GT(d.p95_px, 5);  // it was indeed a bad model
  o.lensmodel = truth.lensmodel_name();
  const auto splined = calibrate(scene.views, o);
  EXPECT_TRUE(splined.ok) << (splined.problems.empty() ? "" : splined.problems[0]);
}

// A solve cut short (here by a cap of 2 steps a pass) is never passed off as a result: the gate
// says it did not converge, the model is still returned for inspection.
TEST(CalibrateStress, ASolveThatDoesNotConvergeIsMarkedNotOk) {
  const CameraModel truth = fisheye_truth();
  const auto so = fisheye_scene(60);
  const auto scene = synthetic::make_scene(truth, so);
  auto o = options_for(truth, so, truth.lensmodel_name());
  o.compute_uncertainty = false;
  o.max_solver_iterations = 2;
  const auto cut = calibrate(scene.views, o);
  EXPECT_FALSE(cut.ok);
  ASSERT_FALSE(cut.problems.empty());
  EXPECT_NE(cut.problems.back().find("did not converge in 2 steps"), std::string::npos) << cut.problems.back();
  EXPECT_TRUE(cut.model.has_value());
  o.max_solver_iterations = 100;
  const auto full = calibrate(scene.views, o);
  EXPECT_TRUE(full.ok) << (full.problems.empty() ? "" : full.problems[0]);
  EXPECT_LE(full.stages.back().iterations, 100 * full.stages.back().passes);
}

TEST(CalibrateStress, BadOptionsAreRefused) {
  CalibrateOptions o;
  EXPECT_THROW(o.validate(), InvalidArgument);
  o.lensmodel = "LENSMODEL_CAHVORE_linearity=0.00";
  o.imager_width_px = o.imager_height_px = 100;
  o.object_width_n = 5;
  o.object_spacing_m = 0.1;
  EXPECT_THROW(o.validate(), InvalidArgument);
  o.lensmodel = "LENSMODEL_NOPE";
  EXPECT_THROW(o.validate(), InvalidArgument);
  o.lensmodel = "LENSMODEL_OPENCV4";
  o.validate();
  for (const double f : {0.0, -0.1, 1.5, double(NAN)}) {
    CalibrateOptions bad = o;
    bad.max_edge_outlier_fraction = f;
    EXPECT_THROW(bad.validate(), InvalidArgument) << f;
  }
  {
    CalibrateOptions bad = o;
    bad.max_solver_iterations = 0;
    EXPECT_THROW(bad.validate(), InvalidArgument);
  }
  o.object_spacing_m = NAN;
  EXPECT_THROW(o.validate(), InvalidArgument);
}

}  // namespace
}  // namespace skyshade::calib
