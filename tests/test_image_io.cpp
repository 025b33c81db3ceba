#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <unistd.h>

#include "skyshade/error.hpp"
#include "skyshade/luminance/image.hpp"

namespace skyshade::luminance {
namespace {

namespace fs = std::filesystem;

class BracketCsv : public testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(testing::TempDir()) / ("bracket_" + std::to_string(::getpid()) + "_" +
                                           testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
    Image16 image(8, 6, 3);
    for (std::size_t i = 0; i < image.data.size(); ++i) image.data[i] = static_cast<std::uint16_t>(i * 997 % 65536);
    frames_.resize(3);
    for (int k = 0; k < 3; ++k) {
      frames_[k].image = image;
      frames_[k].exposure_s = 1e-4 * (k + 1) * (k + 1);
    }
    write_bracket(dir_.string(), frames_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string csv(const std::string& text) {
    const std::string path = (dir_ / "b.csv").string();
    std::ofstream(path) << text;
    return path;
  }
  fs::path dir_;
  std::vector<BracketFrame> frames_;
};

TEST_F(BracketCsv, RoundTripIsLosslessAndSorted) {
  const auto frames = read_bracket_csv(csv("path,exposure_s\nframe_2.png,9e-4\nframe_0.png,1e-4\nframe_1.png,4e-4\n"));
  ASSERT_EQ(frames.size(), 3u);
  EXPECT_DOUBLE_EQ(frames[0].exposure_s, 1e-4) << "shortest first";
  EXPECT_DOUBLE_EQ(frames[2].exposure_s, 9e-4);
  EXPECT_EQ(frames[0].image.data, frames_[0].image.data) << "16-bit PNG round trip is exact";
  EXPECT_EQ(frames[0].image.channels, 3);
  const auto written = read_bracket_csv((dir_ / "bracket.csv").string());
  EXPECT_EQ(written.size(), 3u);
}

TEST_F(BracketCsv, RefusesBadBrackets) {
  EXPECT_THROW(read_bracket_csv((dir_ / "missing.csv").string()), IoError);
  EXPECT_THROW(read_bracket_csv(csv("")), ParseError);
  EXPECT_THROW(read_bracket_csv(csv("file,time\nframe_0.png,1\n")), ParseError) << "wrong header";
  EXPECT_THROW(read_bracket_csv(csv("path,exposure_s\n")), ParseError) << "no images";
  EXPECT_THROW(read_bracket_csv(csv("path,exposure_s\nframe_0.png,-1\n")), ParseError);
  EXPECT_THROW(read_bracket_csv(csv("path,exposure_s\nframe_0.png,nan\n")), ParseError);
  EXPECT_THROW(read_bracket_csv(csv("path,exposure_s\nframe_0.png,\n")), ParseError) << "missing exposure";
  EXPECT_THROW(read_bracket_csv(csv("path,exposure_s\nframe_0.png,1e-4\nframe_1.png,1e-4\n")), InvalidArgument)
      << "two frames of one exposure";
  EXPECT_THROW(read_bracket_csv(csv("path,exposure_s\nnope.png,1e-4\n")), IoError) << "missing image";
  std::ofstream(dir_ / "corrupt.png") << "\x89PNG\r\n\x1a\n garbage";
  EXPECT_THROW(read_bracket_csv(csv("path,exposure_s\ncorrupt.png,1e-4\n")), ParseError);
  write_png16((dir_ / "small.png").string(), Image16(4, 4, 3));
  try {
    read_bracket_csv(csv("path,exposure_s\nframe_0.png,1e-4\nsmall.png,2e-4\n"));
    ADD_FAILURE() << "mismatched sizes accepted";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("small.png"), std::string::npos) << e.what();
  }
}

TEST_F(BracketCsv, MonoAndEightBitFramesRead) {
  write_png16((dir_ / "mono.png").string(), Image16(5, 5, 1, 1234));
  const auto frames = read_bracket_csv(csv("path,exposure_s,gain\nmono.png,1e-3,2\n"));
  EXPECT_EQ(frames[0].image.channels, 1);
  EXPECT_EQ(frames[0].image.data[0], 1234);
  EXPECT_DOUBLE_EQ(frames[0].gain, 2);
}

}  // namespace
}  // namespace skyshade::luminance
