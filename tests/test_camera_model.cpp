#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/error.hpp"
#include "test_paths.hpp"

namespace skyshade::calib {
namespace {

constexpr double kRoundTripTolerance_px = 1e-6;

std::string fixture(const std::string& name) { return test::fixtures_dir() + "/camera-models/" + name; }

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// Every mrcal 2.2 lens model with plausible intrinsics for a 1000 x 800 imager.
std::vector<CameraModel> every_lens_model() {
  std::vector<CameraModel> models;
  const std::vector<double> core = {500, 510, 499.5, 399.5};
  auto with = [&](std::vector<double> extra) {
    std::vector<double> v = core;
    v.insert(v.end(), extra.begin(), extra.end());
    return v;
  };
  models.push_back(CameraModel::from_parameters("LENSMODEL_PINHOLE", core, 1000, 800));
  models.push_back(CameraModel::from_parameters("LENSMODEL_STEREOGRAPHIC", core, 1000, 800));
  models.push_back(CameraModel::from_parameters("LENSMODEL_LONLAT", {300, 300, 499.5, 399.5}, 1000, 800));
  models.push_back(CameraModel::from_parameters("LENSMODEL_LATLON", {300, 300, 499.5, 399.5}, 1000, 800));
  models.push_back(CameraModel::from_parameters("LENSMODEL_OPENCV4", with({-0.1, 0.02, 1e-4, -2e-4}), 1000, 800));
  models.push_back(CameraModel::from_parameters("LENSMODEL_OPENCV5", with({-0.1, 0.02, 1e-4, -2e-4, -0.003}), 1000, 800));
  models.push_back(CameraModel::from_parameters(
      "LENSMODEL_OPENCV8", with({0.3, 0.02, 1e-4, -2e-4, 1e-4, 0.6, 0.08, 0.001}), 1000, 800));
  models.push_back(CameraModel::from_parameters(
      "LENSMODEL_OPENCV12", with({-0.1, 0.02, 1e-4, -2e-4, 0, 0, 0, 0, 1e-4, -1e-4, 2e-4, 1e-5}), 1000, 800));
  models.push_back(CameraModel::from_parameters("LENSMODEL_CAHVOR", with({0.01, -0.02, 0, -0.05, 0.01}), 1000, 800));
  models.push_back(CameraModel::from_parameters("LENSMODEL_CAHVORE_linearity=0.30",
                                                with({0.01, -0.02, 0, -0.05, 0.01, 0, 0, 0}), 1000, 800));
  models.push_back(CameraModel::load(fixture("fisheye200-splined.cameramodel")));
  return models;
}

TEST(CameraModel, LoadsMrcalPythonFilesWithOptimizationInputs) {
  const CameraModel splined = CameraModel::load(fixture("figueroa-splined.cameramodel"));
  EXPECT_EQ(splined.lensmodel_name(), "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170");
  EXPECT_EQ(splined.width_px(), 6016);
  EXPECT_EQ(splined.height_px(), 4016);
  EXPECT_EQ(splined.intrinsics().size(), 4u + 2u * 30u * 20u);
  EXPECT_NEAR(splined.intrinsics()[0], 2018.958210, 1e-5);
  EXPECT_TRUE(splined.is_splined());
  EXPECT_TRUE(splined.supports_rays_behind());

  const CameraModel opencv8 = CameraModel::load(fixture("figueroa-opencv8.cameramodel"));
  EXPECT_EQ(opencv8.lensmodel_name(), "LENSMODEL_OPENCV8");
  EXPECT_EQ(opencv8.intrinsics().size(), 12u);
  EXPECT_DOUBLE_EQ(opencv8.intrinsics()[0], 2073.872915);
  EXPECT_FALSE(opencv8.supports_rays_behind());
}

TEST(CameraModel, FixturesAreTheExternalFiles) {
  // fixtures/camera-models copies ../shared/external/mrcal-figueroa; they must not drift.
  const std::string external = test::external_dir() + "/mrcal-figueroa/";
  if (!std::filesystem::exists(external)) GTEST_SKIP() << "no " << external << " on this machine";
  EXPECT_EQ(read_text(fixture("figueroa-splined.cameramodel")), read_text(external + "splined-0.cameramodel"));
  EXPECT_EQ(read_text(fixture("figueroa-opencv8.cameramodel")), read_text(external + "opencv8-0.cameramodel"));
}

TEST(CameraModel, UnprojectThenProjectRoundTripsForEveryLensModel) {
  for (const CameraModel& model : every_lens_model()) {
    SCOPED_TRACE(model.lensmodel_name());
    std::vector<Eigen::Vector2d> q;
    for (double v = 0; v <= model.height_px() - 1; v += (model.height_px() - 1) / 20.0)
      for (double u = 0; u <= model.width_px() - 1; u += (model.width_px() - 1) / 20.0) q.emplace_back(u, v);
    std::vector<PointStatus> status;
    const auto rays = model.unproject(q, &status);
    std::vector<Eigen::Vector3d> good;
    std::vector<Eigen::Vector2d> good_q;
    for (std::size_t i = 0; i < q.size(); ++i) {
      if (status[i] == PointStatus::kOk) {
        EXPECT_NEAR(rays[i].norm(), 1.0, 1e-12);
        good.push_back(rays[i]);
        good_q.push_back(q[i]);
      } else {
        EXPECT_TRUE(rays[i].array().isNaN().all()) << "invalid points must not carry values";
      }
    }
    EXPECT_GT(good.size(), q.size() / 2);
    std::vector<PointStatus> status_back;
    const auto back = model.project(good, &status_back);
    for (std::size_t i = 0; i < good.size(); ++i) {
      ASSERT_EQ(status_back[i], PointStatus::kOk);
      EXPECT_LT((back[i] - good_q[i]).norm(), kRoundTripTolerance_px) << "at " << good_q[i].transpose();
    }
  }
}

TEST(CameraModel, BatchedEqualsOneAtATime) {
  const CameraModel model = CameraModel::load(fixture("figueroa-splined.cameramodel"));
  std::mt19937 rng(7);
  std::normal_distribution<double> n(0, 1);
  std::vector<Eigen::Vector3d> p;
  for (int i = 0; i < 300; ++i) p.emplace_back(n(rng), n(rng), n(rng) + 1.5);
  p.emplace_back(NAN, 0, 1);
  p.emplace_back(0, 0, -1);
  std::vector<PointStatus> batch_status;
  const auto batch = model.project(p, &batch_status);
  for (std::size_t i = 0; i < p.size(); ++i) {
    std::vector<PointStatus> one_status;
    const auto one = model.project(std::vector<Eigen::Vector3d>{p[i]}, &one_status);
    EXPECT_EQ(one_status[0], batch_status[i]);
    if (has_value(batch_status[i])) {
      EXPECT_EQ(one[0], batch[i]);
    }
  }
}

TEST(CameraModel, ValidityIsExplicit) {
  const CameraModel opencv8 = CameraModel::load(fixture("figueroa-opencv8.cameramodel"));
  std::vector<PointStatus> s;
  const auto q = opencv8.project({{0, 0, 1}, {0.3, 0.1, -1}, {1, 0, 0}, {NAN, 0, 1}, {0, 0, 0},
                                  {INFINITY, 0, 1}, {50, 0, 1}},
                                 &s);
  EXPECT_EQ(s[0], PointStatus::kOk);
  EXPECT_EQ(s[1], PointStatus::kBehindCamera) << "OPENCV models cannot represent rays behind";
  EXPECT_EQ(s[2], PointStatus::kBehindCamera) << "z = 0 is not in front";
  EXPECT_EQ(s[3], PointStatus::kNotFinite);
  EXPECT_EQ(s[4], PointStatus::kNotFinite) << "a zero vector is no ray";
  EXPECT_EQ(s[5], PointStatus::kNotFinite);
  EXPECT_EQ(s[6], PointStatus::kOutsideImager);
  EXPECT_TRUE(std::isfinite(q[6].x())) << "outside-imager projections keep their value";
  EXPECT_TRUE(std::isnan(q[1].x()));

  const CameraModel splined = CameraModel::load(fixture("figueroa-splined.cameramodel"));
  splined.project({{0, 0, 1}, {1, 0, -0.3}, {0, 0, -1}}, &s);
  EXPECT_EQ(s[0], PointStatus::kOk);
  EXPECT_EQ(s[1], PointStatus::kOutsideKnots) << "107 deg is beyond a 170 deg spline";
  EXPECT_EQ(s[2], PointStatus::kBehindCamera);

  std::vector<PointStatus> us;
  splined.unproject({{NAN, 10}, {-1e6, 10}}, &us);
  EXPECT_EQ(us[0], PointStatus::kNotFinite);
  EXPECT_FALSE(has_value(us[1]));
}

TEST(CameraModel, SplinedBeyond180Degrees) {
  const CameraModel fisheye = CameraModel::load(fixture("fisheye200-splined.cameramodel"));
  // Rays 95 deg off the axis (5 deg behind the image plane) project and come back, along x
  // and along y (the fixture's 16 x 16 knots span 200 deg both ways).
  const double a = 95.0 * M_PI / 180;
  std::vector<Eigen::Vector3d> rays = {{std::sin(a), 0, std::cos(a)}, {-0.1, -std::sin(a), std::cos(a)}};
  std::vector<PointStatus> s;
  const auto q = fisheye.project(rays, &s);
  ASSERT_EQ(s[0], PointStatus::kOk);
  ASSERT_EQ(s[1], PointStatus::kOk);
  const auto back = fisheye.unproject(q, &s);
  for (int i = 0; i < 2; ++i) {
    ASSERT_EQ(s[i], PointStatus::kOk);
    EXPECT_LT(std::acos(std::min(1.0, back[i].dot(rays[i]))), 1e-9);
    EXPECT_LT(back[i].z(), 0) << "the ray is behind the camera's image plane";
  }
}

TEST(CameraModel, SaveLoadRoundTrip) {
  for (const CameraModel& model : every_lens_model()) {
    SCOPED_TRACE(model.lensmodel_name());
    const std::string path = testing::TempDir() + "/roundtrip.cameramodel";
    model.save(path);
    const CameraModel loaded = CameraModel::load(path);
    EXPECT_EQ(loaded.lensmodel_name(), model.lensmodel_name());
    EXPECT_EQ(loaded.width_px(), model.width_px());
    ASSERT_EQ(loaded.intrinsics().size(), model.intrinsics().size());
    for (std::size_t i = 0; i < model.intrinsics().size(); ++i)
      EXPECT_EQ(loaded.intrinsics()[i], model.intrinsics()[i]) << "saving must not lose precision";
    EXPECT_EQ(loaded.rt_cam_ref(), model.rt_cam_ref());
  }
}

// A model with mrcal's optimization_inputs: save() writes them as mrcal's Python does
// ('icam_intrinsics', then a b'...' literal), and our own reader (mrcal's C parser) still takes the
// file. (mrcal's Python decoding them: tests/mrcal_tools_crosscheck.py.)
TEST(CameraModel, OptimizationInputsAreWrittenAndTheFileStillLoads) {
  CameraModel model = every_lens_model().front();
  EXPECT_FALSE(model.has_optimization_inputs());
  // Base 85 has '#', braces and parentheses: the pre-scan and mrcal's parser must see a string.
  const std::string text = "P)h>@6aWAK2mk;8Apmb1{}()#$%&*+-;<=>?@^_`|~";
  model.set_optimization_inputs(text, 0);
  EXPECT_TRUE(model.has_optimization_inputs());
  const std::string path = testing::TempDir() + "/with-inputs.cameramodel";
  model.save(path);
  std::ifstream in(path);
  std::ostringstream read;
  read << in.rdbuf();
  const std::string file = read.str();
  EXPECT_NE(file.find("'icam_intrinsics': 0,"), std::string::npos) << file;
  EXPECT_NE(file.find("'optimization_inputs': b'" + text + "',"), std::string::npos) << file;
  const CameraModel loaded = CameraModel::load(path);
  EXPECT_EQ(loaded.intrinsics(), model.intrinsics());
  EXPECT_FALSE(loaded.has_optimization_inputs());  // the C reader skips them
  // Anything that could end the literal early, or a negative index, is refused.
  EXPECT_THROW(model.set_optimization_inputs("abc'def"), InvalidArgument);
  EXPECT_THROW(model.set_optimization_inputs("abc\\def"), InvalidArgument);
  EXPECT_THROW(model.set_optimization_inputs("abc\ndef"), InvalidArgument);
  EXPECT_THROW(model.set_optimization_inputs("abc", -1), InvalidArgument);
}

class BadModelFile : public testing::Test {
 protected:
  std::string write(const std::string& name, const std::string& content) {
    const std::string path = testing::TempDir() + "/" + name;
    std::ofstream(path, std::ios::binary) << content;
    return path;
  }
  // The error must be a ParseError naming the file.
  void expect_parse_error(const std::string& path, const std::string& fragment = "") {
    try {
      CameraModel::load(path);
      ADD_FAILURE() << "loaded a bad model " << path;
    } catch (const ParseError& e) {
      EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
      if (!fragment.empty()) {
        EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
      }
    }
  }
  const std::string good_ =
      "{ 'lensmodel': 'LENSMODEL_PINHOLE', 'intrinsics': [500, 500, 320, 240],\n"
      "  'imagersize': [640, 480], 'extrinsics': [0, 0, 0, 0, 0, 0] }\n";
};

TEST_F(BadModelFile, GoodControlLoads) { EXPECT_NO_THROW(CameraModel::load(write("good.cameramodel", good_))); }

TEST_F(BadModelFile, MissingFileIsAnIoError) {
  EXPECT_THROW(CameraModel::load(testing::TempDir() + "/no-such.cameramodel"), IoError);
}

TEST_F(BadModelFile, Empty) { expect_parse_error(write("empty.cameramodel", "  \n"), "empty"); }

TEST_F(BadModelFile, Garbled) {
  expect_parse_error(write("garbled.cameramodel", "{ 'lensmodel': LENSMODEL_PINHOLE }}}"));
  expect_parse_error(write("binary.cameramodel", std::string("\x7f" "ELF\0\0\x01", 7)), "NUL");
}

TEST_F(BadModelFile, Truncated) {
  const std::string full = read_text(fixture("figueroa-splined.cameramodel"));
  for (std::size_t length = 10; length < full.size() - 10; length += full.size() / 53)
    expect_parse_error(write("truncated.cameramodel", full.substr(0, length)));
}

TEST_F(BadModelFile, CommentRunningToTheEnd) {
  // mrcal 2.2 reads past its buffer on a comment without a final newline (ASan found it).
  expect_parse_error(write("comment.cameramodel", "# generated"));
  std::string text = good_;
  text += "# trailing comment, no newline";
  EXPECT_NO_THROW(CameraModel::load(write("trailing.cameramodel", text)));
}

TEST_F(BadModelFile, EveryTruncationIsRefusedCleanly) {
  // Every prefix of a valid model either loads (only the whole) or is a ParseError: no crash,
  // no read out of bounds (this test means most under ASan).
  for (std::size_t length = 0; length < good_.size() - 2; ++length) {
    SCOPED_TRACE(length);
    EXPECT_THROW(CameraModel::parse(good_.substr(0, length), "prefix"), ParseError);
  }
  EXPECT_NO_THROW(CameraModel::parse(good_, "whole"));
}

TEST_F(BadModelFile, RandomCorruptionNeverCrashes) {
  // Byte flips, deletions and insertions: each result loads as a valid model or is refused.
  std::mt19937 rng(1234);
  const std::string alphabet = "{}[]()'\"#,:.-+e0123456789 \nabcxyzLENSMODEL_";
  for (int trial = 0; trial < 3000; ++trial) {
    std::string text = good_;
    for (int edit = 0; edit < 1 + trial % 4; ++edit) {
      const std::size_t at = rng() % text.size();
      const char c = alphabet[rng() % alphabet.size()];
      switch (rng() % 3) {
        case 0: text[at] = c; break;
        case 1: text.erase(at, 1); break;
        default: text.insert(at, 1, c); break;
      }
    }
    try {
      const CameraModel m = CameraModel::parse(text, "corrupt");
      for (double v : m.intrinsics()) ASSERT_TRUE(std::isfinite(v));
    } catch (const ParseError&) {
    }
  }
}

TEST_F(BadModelFile, NotFiniteIntrinsics) {
  std::string text = good_;
  text.replace(text.find("500, 500"), 8, "nan, 500");
  const std::string path = write("nan.cameramodel", text);
  try {
    CameraModel::load(path);
    ADD_FAILURE() << "loaded NaN intrinsics";
  } catch (const ParseError& e) {
    // mrcal may refuse it itself, or hand it to us; either way a clear parse error.
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos);
  }
}

TEST_F(BadModelFile, FiniteButAbsurdValues) {
  // Issue 28: these loaded, and every projection through them was garbage or overflowed.
  const std::string opencv4 =
      "{ 'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': [500, 500, 320, 240, 0.1, 0, 0, 0],\n"
      "  'imagersize': [640, 480], 'extrinsics': [0, 0, 0, 0, 0, 0] }\n";
  EXPECT_NO_THROW(CameraModel::load(write("opencv4.cameramodel", opencv4)));
  struct Case {
    std::string from, to, fragment;
  };
  for (const Case& c : std::vector<Case>{{"[500, 500,", "[1e-320, 500,", "fx="},
                                         {"[500, 500,", "[500, 1e300,", "fy="},
                                         {"320, 240, 0.1", "1e12, 240, 0.1", "cx="},
                                         {"0.1, 0, 0, 0]", "1e308, 0, 0, 0]", "intrinsics[4]"},
                                         {"[0, 0, 0, 0, 0, 0]", "[1e308, 0, 0, 0, 0, 0]", "rt_cam_ref[0]"},
                                         {"[0, 0, 0, 0, 0, 0]", "[0, 0, 0, 0, 0, -1e300]", "rt_cam_ref[5]"}}) {
    std::string text = opencv4;
    text.replace(text.find(c.from), c.from.size(), c.to);
    SCOPED_TRACE(c.to);
    expect_parse_error(write("absurd.cameramodel", text), c.fragment);
  }
}

TEST_F(BadModelFile, UnknownLensModel) {
  std::string text = good_;
  text.replace(text.find("LENSMODEL_PINHOLE"), 17, "LENSMODEL_FANCY99");
  expect_parse_error(write("unknown.cameramodel", text), "LENSMODEL_OPENCV8");
  EXPECT_THROW(CameraModel::from_parameters("LENSMODEL_FANCY99", {1, 1, 0, 0}, 10, 10), ParseError);
}

TEST_F(BadModelFile, WrongIntrinsicsCountOrSize) {
  std::string text = good_;
  text.replace(text.find("320, 240"), 8, "320");
  expect_parse_error(write("count.cameramodel", text));
  EXPECT_THROW(CameraModel::from_parameters("LENSMODEL_PINHOLE", {1, 1, 0}, 10, 10), ParseError);
  EXPECT_THROW(CameraModel::from_parameters("LENSMODEL_PINHOLE", {1, 1, 0, 0}, 0, 10), ParseError);
  EXPECT_THROW(CameraModel::from_parameters("LENSMODEL_PINHOLE", {-1, 1, 0, 0}, 10, 10), ParseError);
  EXPECT_THROW(CameraModel::from_parameters("LENSMODEL_PINHOLE", {1, INFINITY, 0, 0}, 10, 10), ParseError);
}

// Issue 28: mrcal 2.2 aborts (assert) on splines outside its domain; each is refused first.
TEST_F(BadModelFile, SplinesOutsideMrcalsDomain) {
  for (const std::string config : {"order=0_Nx=10_Ny=10_fov_x_deg=100", "order=1_Nx=10_Ny=10_fov_x_deg=100",
                                   "order=4_Nx=10_Ny=10_fov_x_deg=100", "order=3_Nx=3_Ny=10_fov_x_deg=100",
                                   "order=2_Nx=10_Ny=2_fov_x_deg=100", "order=3_Nx=10_Ny=10_fov_x_deg=0",
                                   "order=3_Nx=10_Ny=10_fov_x_deg=360", "order=3_Nx=1001_Ny=10_fov_x_deg=100"}) {
    const std::string name = "LENSMODEL_SPLINED_STEREOGRAPHIC_" + config;
    SCOPED_TRACE(name);
    EXPECT_THROW(validate_lensmodel_name(name), InvalidArgument);
    // The Nx x Ny x 2 + 4 intrinsics mrcal's reader expects, so that only the domain is wrong.
    const int nx = std::stoi(config.substr(config.find("Nx=") + 3)), ny = std::stoi(config.substr(config.find("Ny=") + 3));
    std::string text = "{ 'lensmodel': '" + name + "', 'intrinsics': [100, 100, 50, 50";
    for (int k = 0; k < 2 * nx * ny; ++k) text += ", 0";
    text += "], 'imagersize': [100, 100], 'extrinsics': [0, 0, 0, 0, 0, 0] }\n";
    expect_parse_error(write("domain.cameramodel", text), "lens model");
  }
  EXPECT_NO_THROW(validate_lensmodel_name("LENSMODEL_SPLINED_STEREOGRAPHIC_order=2_Nx=3_Ny=3_fov_x_deg=100"));
  EXPECT_NO_THROW(validate_lensmodel_name("LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170"));
}

// mrcal 2.2 stores the spline's configuration in unsigned 16-bit fields: a negative or too
// large value wraps (fov_x_deg=-170 -> 65366, 65706 -> 170 silently); the text is checked.
TEST(LensmodelName, SplineConfigThatMrcalWouldWrapIsRefused) {
  const std::string prefix = "LENSMODEL_SPLINED_STEREOGRAPHIC_";
  const std::pair<std::string, std::string> cases[] = {
      {"order=3_Nx=30_Ny=20_fov_x_deg=-170", "fov_x_deg=-170 is not a whole number in [0, 65535]"},
      {"order=3_Nx=30_Ny=20_fov_x_deg=65706", "fov_x_deg=65706 is not a whole number in [0, 65535] (mrcal 2.2 reads it as 170)"},
      {"order=3_Nx=65566_Ny=20_fov_x_deg=170", "Nx=65566"},
      {"order=3_Nx=30_Ny=-20_fov_x_deg=170", "Ny=-20"}};
  for (const auto& [config, expected] : cases) {
    SCOPED_TRACE(config);
    try {
      validate_lensmodel_name(prefix + config);
      ADD_FAILURE() << "accepted";
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what();
    }
  }
  EXPECT_NO_THROW(validate_lensmodel_name(prefix + "order=3_Nx=30_Ny=20_fov_x_deg=359"));
}

TEST_F(BadModelFile, HugeNumberIsRefusedBeforeMrcal) {
  // mrcal 2.2's parser crashed (SIGSEGV) on a number 16 million digits long.
  std::string text = good_;
  text.replace(text.find("320"), 3, std::string(16'000'000, '3'));
  expect_parse_error(write("huge-number.cameramodel", text), "token longer than");
  text = good_;
  text.replace(text.find("320"), 3, std::string(1000, '3'));  // long, but under the cap: mrcal's call
  EXPECT_THROW(CameraModel::load(write("long-number.cameramodel", text)), ParseError);
}

TEST_F(BadModelFile, OnlyBoundedRegularFilesAreRead) {
  const std::string dir = testing::TempDir() + "/model-dir.cameramodel";
  std::filesystem::create_directories(dir);
  EXPECT_THROW(CameraModel::load(dir), IoError);
  EXPECT_THROW(CameraModel::load("/dev/zero"), IoError);  // grew without bound before
  const std::string fifo = testing::TempDir() + "/model.fifo";
  std::filesystem::remove(fifo);
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  EXPECT_THROW(CameraModel::load(fifo), IoError);  // blocked forever before
  // A sparse file over the cap: refused from its size, without reading it.
  const std::string big = testing::TempDir() + "/big.cameramodel";
  { std::ofstream(big) << good_; }
  std::filesystem::resize_file(big, kMaxCameraModelBytes + 1);
  try {
    CameraModel::load(big);
    ADD_FAILURE() << "read a file over the cap";
  } catch (const LimitExceeded& e) {
    EXPECT_EQ(e.limit(), "max_file_bytes");
    EXPECT_NE(std::string(e.what()).find("too large"), std::string::npos) << e.what();
  }
  std::filesystem::remove(big);
  // save() must not replace a FIFO (or a device) with a regular file.
  const CameraModel good = CameraModel::parse(good_);
  EXPECT_THROW(good.save(fifo), IoError);
  struct stat st {};
  ASSERT_EQ(::stat(fifo.c_str(), &st), 0);
  EXPECT_TRUE(S_ISFIFO(st.st_mode));
  std::filesystem::remove(fifo);
}

}  // namespace
}  // namespace skyshade::calib
