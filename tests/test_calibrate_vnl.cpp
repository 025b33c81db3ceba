// corners.vnl reading and writing (mrcal-calibrate-cameras --corners-cache).
#include <cmath>
#include <cstdio>
#include <string>

#include <gtest/gtest.h>

#include "skyshade/calib/corners_vnl.hpp"
#include "skyshade/error.hpp"

namespace skyshade::calib {
namespace {

TEST(CornersVnl, LevelLegendGivesPowersOfTwo) {
  const std::string text =
      "# filename x y level\n"
      "a.png 1 2 0\n"
      "a.png 3 4 1\n"
      "a.png 5 6 -\n"
      "a.png 7 8 -1\n"
      "b.png - - -\n"
      "c.png 1 1 2\n"
      "c.png - - -\n"
      "c.png 2 2 0\n"
      "c.png 3 3 0\n";
  const CornersVnl c = parse_corners_vnl(text);
  ASSERT_EQ(c.views.size(), 3u);
  EXPECT_FALSE(c.weights_column);
  EXPECT_EQ(c.points_per_view, 4);
  EXPECT_EQ(c.nundetected_views, 1u);
  EXPECT_EQ(c.views[0].points[0], Eigen::Vector3d(1, 2, 1.0));
  EXPECT_EQ(c.views[0].points[1], Eigen::Vector3d(3, 4, 0.5));
  EXPECT_LT(c.views[0].points[2].z(), 0);
  EXPECT_LT(c.views[0].points[3].z(), 0);
  EXPECT_TRUE(c.views[1].points.empty());
  EXPECT_EQ(c.views[2].points[0].z(), 0.25);
  EXPECT_EQ(c.nmissing, 3u);
}

TEST(CornersVnl, WeightLegendIsTakenAsIs) {
  const CornersVnl c = parse_corners_vnl("#filename x y weight\na 1 2 0.7\na 3 4 0\n");
  EXPECT_TRUE(c.weights_column);
  EXPECT_EQ(c.views[0].points[0].z(), 0.7);
  EXPECT_LT(c.views[0].points[1].z(), 0);  // weight 0: skipped, as mrcal does
}

TEST(CornersVnl, ExplicitColumnOverridesLegend) {
  CornersVnlReadOptions o;
  o.column = VnlColumn::kWeight;
  const CornersVnl c = parse_corners_vnl("# filename x y level\na 1 2 3\n", o);
  EXPECT_EQ(c.views[0].points[0].z(), 3.0);
  ASSERT_EQ(c.warnings.size(), 1u);  // said, not silent
  EXPECT_NE(c.warnings[0].find("legend says"), std::string::npos) << c.warnings[0];
}

TEST(CornersVnl, GarbledOrMisplacedLegendIsRefused) {
  // Issue 28: a garbled legend was read as a comment, silently changing what the 4th column means.
  const CornersVnlReadOptions o;
  for (const char* text : {"# filename x y wieght\na 1 2 3\n", "# filename x y level extra\na 1 2 3\n",
                           "# filename y x level\na 1 2 3\n", "#filename x\na 1 2 3\n",
                           "a 1 2 3\n# filename x y weight\na 1 2 3\n",
                           "# filename x y weight\n# filename x y weight\na 1 2 3\n"}) {
    SCOPED_TRACE(text);
    EXPECT_THROW(parse_corners_vnl(text, o, "c.vnl"), ParseError);
  }
  // Other comments stay comments.
  EXPECT_NO_THROW(parse_corners_vnl("# made by mrcal\n# filename x y weight\n## note\na 1 2 0.5\n", o, "c.vnl"));
}

TEST(CornersVnl, NumbersAreDecimalOnly) {
  const CornersVnlReadOptions o;
  // The last: a fractional level (it was truncated). Below: a negative level of -1.7e33, found by
  // fuzz_corners_vnl, was cast to int (undefined behaviour); it is a refused point.
  for (const char* text : {"a 0x10 2 1\n", "a 1 2 0x1\n", "a 1,5 2 1\n", "a 1 2 6.5\n"}) {
    SCOPED_TRACE(text);
    EXPECT_THROW(parse_corners_vnl(text, o, "c.vnl"), ParseError);
  }
  EXPECT_NO_THROW(parse_corners_vnl("# filename x y level\na 1 2 -1.66667e+33\n", o, "c.vnl"));  // refused point, no UB
}

TEST(CornersVnl, RealFigueroaFileReads) {
  const CornersVnl c =
      read_corners_vnl(std::string(SKYSHADE_EXTERNAL_DIR) + "/mrcal-figueroa/cam0-corners.vnl");
  EXPECT_EQ(c.views.size(), 186u);
  EXPECT_EQ(c.points_per_view, 100);
  EXPECT_TRUE(c.weights_column);
  EXPECT_EQ(c.nrows, 18600u);
}

TEST(CornersVnl, MalformedLinesNameTheLine) {
  try {
    parse_corners_vnl("# filename x y level\na 1 2 0\na 1 zz 0\n", {}, "f.vnl");
    FAIL();
  } catch (const ParseError& e) {
    EXPECT_NE(std::string(e.what()).find("f.vnl:3"), std::string::npos) << e.what();
  }
  EXPECT_THROW(parse_corners_vnl("a 1 2 3 4\n"), ParseError);
  EXPECT_THROW(parse_corners_vnl("a 1\n"), ParseError);
  EXPECT_THROW(parse_corners_vnl("a 1 2 x\n"), ParseError);
  EXPECT_THROW(parse_corners_vnl("a 1 2 99\n"), ParseError);
  EXPECT_THROW(parse_corners_vnl("# filename x y banana\na 1 2 3\n"), ParseError);
  EXPECT_THROW(parse_corners_vnl(std::string("a 1 2 0\0\n", 9)), ParseError);
}

TEST(CornersVnl, InconsistentGridSizeIsRefused) {
  try {
    parse_corners_vnl("a 1 2 0\na 1 2 0\nb 1 2 0\n", {}, "g.vnl");
    FAIL();
  } catch (const ParseError& e) {
    EXPECT_NE(std::string(e.what()).find("g.vnl:3"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("'b'"), std::string::npos) << e.what();
  }
  CornersVnlReadOptions o;
  o.points_per_view = 4;
  EXPECT_THROW(parse_corners_vnl("a 1 2 0\na 1 2 0\n", o), ParseError);
}

TEST(CornersVnl, NonFiniteAndOutOfImagePointsAreMarkedAndCounted) {
  CornersVnlReadOptions o;
  o.imager_width_px = 100;
  o.imager_height_px = 50;
  const CornersVnl c = parse_corners_vnl(
      "a nan 2 0\na 1 inf 0\na 1 2 nan\na 150 2 0\na 1 60 0\na 99.4 49.4 0\n", o);
  EXPECT_EQ(c.nnonfinite, 3u);
  EXPECT_EQ(c.nout_of_image, 2u);
  EXPECT_EQ(c.nmissing, 0u);
  EXPECT_EQ(c.warnings.size(), 5u);
  for (int i = 0; i < 5; ++i) EXPECT_LT(c.views[0].points[i].z(), 0) << i;
  EXPECT_GT(c.views[0].points[5].z(), 0);
}

TEST(CornersVnl, EmptyAndCommentOnlyFilesGiveNoViews) {
  EXPECT_TRUE(parse_corners_vnl("").views.empty());
  EXPECT_TRUE(parse_corners_vnl("# filename x y level\n\n  \n").views.empty());
}

TEST(CornersVnl, WriteReadRoundTripsExactly) {
  std::vector<ViewCorners> views = {
      {"a.png", {{1.0 / 3.0, 2.5e-7, 1.0}, {-1, -1, -1}, {1e4, 2e3, 0.5}}},
      {"b.png", {}},
      {"c.png", {{1, 2, 0.25}, {3, 4, 1}, {5, 6, 1}}}};
  for (bool w : {true, false}) {
    const CornersVnl back = parse_corners_vnl(format_corners_vnl(views, w));
    ASSERT_EQ(back.views.size(), 3u);
    for (std::size_t i = 0; i < views.size(); ++i) {
      EXPECT_EQ(back.views[i].image, views[i].image);
      ASSERT_EQ(back.views[i].points.size(), views[i].points.size());
      for (std::size_t j = 0; j < views[i].points.size(); ++j) {
        if (views[i].points[j].z() < 0) {
          EXPECT_LT(back.views[i].points[j].z(), 0);
        } else {
          EXPECT_EQ(back.views[i].points[j], views[i].points[j]);
        }
      }
    }
  }
  const std::string path = ::testing::TempDir() + "/rt.vnl";
  write_corners_vnl(path, views);
  EXPECT_EQ(read_corners_vnl(path).views.size(), 3u);
  std::remove(path.c_str());
  EXPECT_THROW(format_corners_vnl({{"has space", {}}}), InvalidArgument);
  EXPECT_THROW(format_corners_vnl({{"x", {{NAN, 1, 1}}}}), InvalidArgument);
  EXPECT_THROW(read_corners_vnl("/nonexistent/x.vnl"), IoError);
}

}  // namespace
}  // namespace skyshade::calib
