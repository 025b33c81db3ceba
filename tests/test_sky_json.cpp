// The sky value and its JSON (luminance/sky.hpp): round trip, today's format_version 1 files
// (skyshade luminance's output as it was written before the writer moved into luminance, and the
// hand-made form the CLI tests use), and hostile files refused naming the field.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>
#include <string>

#include <nlohmann/json.hpp>

#include "skyshade/error.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/sh9.hpp"
#include "skyshade/luminance/sky.hpp"

namespace skyshade::luminance {
namespace {

using Eigen::Vector3d;
using nlohmann::ordered_json;

// A measurement on a small dome with values that need all 17 digits.
SkyMeasurement measurement(const Dome& dome, bool sun) {
  SkyMeasurement m;
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const double k = static_cast<double>(i);
    m.S_rgb.emplace_back(100.0 / 3 + k, 200.0 / 7 + 0.1 * k, std::sqrt(2.0) * (k + 1));
    m.S.push_back(m.S_rgb.back().dot(Vector3d(0.2126, 0.7152, 0.0722)));
    m.coverage.push_back(1 - k / (3 * static_cast<double>(dome.size())));
  }
  if (sun) {
    m.sun.visible = true;
    m.sun.dir_enu = Vector3d(0.3, -0.4, std::sqrt(1 - 0.25));
    m.sun.centroid_px = Eigen::Vector2d(1023.25, 311.0 / 3);
    m.sun.illuminance_lux = 81234.567;
    m.sun.clipped = true;
    m.sun.exclusion_radius_deg = 0.6123;
    m.sun.pixels = 321;
  }
  for (std::size_t k = 0; k < 9; ++k) {
    const double c = static_cast<double>(k);
    m.sh9[k] = Vector3d(1.0 / (c + 1), 2.0 / (c + 3), -0.5 / (c + 7));
  }
  m.horizontal_illuminance_sky_lux = 12345.678;
  m.horizontal_illuminance_lux = 60000.125;
  return m;
}

// skyshade luminance's writer as it was before it moved into luminance (cli/cmd_luminance.cpp at
// 77d0cd1), informational members included: what today's files hold.
std::string legacy_v1(const SkyMeasurement& m, const Dome& dome) {
  auto vec = [](const Vector3d& v) { return ordered_json{v.x(), v.y(), v.z()}; };
  ordered_json j;
  j["format"] = "skyshade-sky";
  j["format_version"] = 1;
  j["dome"] = dome.spec();
  j["unit"] = "S: integral of luminance over the cell, cd/m^2 * sr (= lux on a surface facing the cell)";
  ordered_json cells = ordered_json::array();
  for (std::size_t i = 0; i < dome.size(); ++i)
    cells.push_back({{"dir_enu", vec(dome.cell(i).dir_enu)}, {"solid_angle_sr", dome.cell(i).solid_angle_sr}});
  j["cells"] = cells;
  j["S"] = m.S;
  ordered_json S_rgb = ordered_json::array();
  for (const auto& s : m.S_rgb) S_rgb.push_back(vec(s));
  j["S_rgb"] = S_rgb;
  j["coverage"] = m.coverage;
  j["sun"] = {{"visible", m.sun.visible},
              {"dir_enu", m.sun.visible ? vec(m.sun.dir_enu) : ordered_json(nullptr)},
              {"illuminance", m.sun.illuminance_lux},
              {"clipped", m.sun.clipped},
              {"estimated", m.sun.estimated},
              {"centroid_px", m.sun.visible ? ordered_json{m.sun.centroid_px.x(), m.sun.centroid_px.y()} : ordered_json(nullptr)},
              {"exclusion_radius_deg", m.sun.exclusion_radius_deg},
              {"pixels", m.sun.pixels}};
  j["sun"]["spa"] = {{"dir_enu", {0, 0.6, 0.8}}, {"azimuth_deg", 0}, {"elevation_deg", 53.13},
                     {"time", "2026-06-21T10:00:00+09:00"}, {"angle_to_measured_deg", nullptr}};
  ordered_json sh = ordered_json::array();
  for (const auto& c : m.sh9) sh.push_back(vec(c));
  j["sh9"] = sh;
  j["sh9_convention"] = "real SH l<=2, order Y00 Y1-1 Y10 Y11 Y2-2 Y2-1 Y20 Y21 Y22, ENU, sky without the sun, RGB";
  j["horizontal_illuminance_lux"] = m.horizontal_illuminance_lux;
  j["horizontal_illuminance_sky_lux"] = m.horizontal_illuminance_sky_lux;
  j["bracket"] = {{"frames", 5}, {"shortest_s", 2e-6}, {"longest_s", 0.32}};
  j["table"] = {{"samples", 1000}, {"boundary_samples", 100}, {"stride_px", 4}};
  j["timings_ms"] = {{"read", 1.0}, {"table", 2.0}, {"merge_and_reduce", 3.0}, {"sun", 4.0}, {"per_frame", 5.0}, {"total", 6.0}};
  return j.dump(1) + "\n";
}

TEST(SkyJson, RoundTripGivesTheSameValue) {
  const Dome dome = Dome::geodesic(3);
  for (const bool sun : {true, false}) {
    const Sky sky = sky_of(measurement(dome, sun), dome);
    const Sky back = parse_sky_json(format_sky_json(sky), "sky.json");
    EXPECT_TRUE(back == sky) << "sun " << sun;
    EXPECT_FALSE(back.sh9_projected);
    // Written again: the same text.
    EXPECT_EQ(format_sky_json(back), format_sky_json(sky));
  }
  // A value without the optional parts (no coverage, horizontal illuminances or measured SH9).
  Sky bare = sky_of(measurement(dome, true), dome);
  bare.coverage.clear();
  bare.horizontal_illuminance_lux.reset();
  bare.horizontal_illuminance_sky_lux.reset();
  bare.sun.centroid_px.reset();
  bare.sh9 = sh9_project_points(bare.cell_dir_enu, bare.S_rgb);
  bare.sh9_projected = true;
  const std::string text = format_sky_json(bare);
  EXPECT_EQ(text.find("\"sh9\""), std::string::npos) << "a projected SH9 is not written";
  EXPECT_TRUE(parse_sky_json(text, "bare.json") == bare);
}

TEST(SkyJson, SkyOfAMeasurementClampsNoiseAndNormalisesTheSun) {
  const Dome dome = Dome::geodesic(2);
  SkyMeasurement m = measurement(dome, true);
  m.S_rgb[1].y() = -1e-9;
  m.sun.dir_enu *= 2;
  const Sky sky = sky_of(m, dome);
  EXPECT_EQ(sky.S_rgb[1].y(), 0);
  EXPECT_EQ(sky.S[1], sky.S_rgb[1].dot(Vector3d(0.2126, 0.7152, 0.0722)));
  EXPECT_EQ(sky.S[0], m.S[0]) << "the same expression as measure_sky's: the same bits";
  EXPECT_NEAR(sky.sun.dir_enu.norm(), 1, 1e-15);
  EXPECT_EQ(sky.cell_dir_enu[3], dome.cell(3).dir_enu);
  m.S_rgb[2].x() = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(sky_of(m, dome), InvalidArgument);
  EXPECT_THROW(sky_of(measurement(dome, false), Dome::geodesic(3)), InvalidArgument);
}

TEST(SkyJson, ReadsTodaysLuminanceOutput) {
  const Dome dome = Dome::geodesic(3);
  for (const bool sun : {true, false}) {
    const SkyMeasurement m = measurement(dome, sun);
    const Sky read = parse_sky_json(legacy_v1(m, dome), "today.json");
    const Sky expected = sky_of(m, dome);
    EXPECT_NEAR((read.sun.dir_enu - expected.sun.dir_enu).norm(), 0, 1e-15);
    Sky same_dir = read;
    same_dir.sun.dir_enu = expected.sun.dir_enu;  // today's writer did not normalise it
    EXPECT_TRUE(same_dir == expected) << "sun " << sun;
  }
}

TEST(SkyJson, ReadsTheHandMadeFormOfTheCliTests) {
  // tests/runtime_cli_test.py's sky: no cells, coverage, sh9 or horizontal illuminance.
  const Dome dome = Dome::geodesic(2);
  ordered_json j = {{"format", "skyshade-sky"}, {"format_version", 1}, {"dome", "geodesic:2"}};
  j["S_rgb"] = ordered_json::array();
  j["S"] = ordered_json::array();
  for (std::size_t i = 0; i < dome.size(); ++i) j["S_rgb"].push_back({300.0, 350.0, 420.0}), j["S"].push_back(350.0);
  j["sun"] = {{"visible", true}, {"dir_enu", {0, 0.6, 0.8}}, {"illuminance", 80000}, {"clipped", false}};
  const Sky s = parse_sky_json(j.dump(), "sky.json");
  ASSERT_EQ(s.cells(), dome.size());
  EXPECT_EQ(s.cell_dir_enu[5], dome.cell(5).dir_enu) << "cells from the dome spec";
  EXPECT_EQ(s.cell_solid_angle_sr[5], dome.cell(5).solid_angle_sr);
  EXPECT_EQ(s.S[0], 350.0) << "S as written";
  EXPECT_TRUE(s.coverage.empty());
  EXPECT_FALSE(s.horizontal_illuminance_lux.has_value());
  EXPECT_TRUE(s.sh9_projected);
  const Sh9Rgb p = sh9_project_points(s.cell_dir_enu, s.S_rgb);
  for (std::size_t k = 0; k < 9; ++k) EXPECT_EQ(s.sh9[k], p[k]);
  EXPECT_EQ(s.sun.illuminance_lux, 80000);
  // Without S: the luminance of S_rgb.
  j.erase("S");
  EXPECT_DOUBLE_EQ(parse_sky_json(j.dump(), "sky.json").S[0], 0.2126 * 300 + 0.7152 * 350 + 0.0722 * 420);
}

// A valid small file to break one member at a time.
ordered_json good() {
  ordered_json j = {{"format", "skyshade-sky"}, {"format_version", 1}, {"dome", "geodesic:1"}};
  const Dome dome = Dome::geodesic(1);
  j["cells"] = ordered_json::array();
  j["S_rgb"] = ordered_json::array();
  for (std::size_t i = 0; i < dome.size(); ++i) {
    const Vector3d& d = dome.cell(i).dir_enu;
    j["cells"].push_back({{"dir_enu", {d.x(), d.y(), d.z()}}, {"solid_angle_sr", dome.cell(i).solid_angle_sr}});
    j["S_rgb"].push_back({1.0, 2.0, 3.0});
  }
  j["sun"] = {{"visible", true}, {"dir_enu", {0, 0.6, 0.8}}, {"illuminance", 5000}};
  return j;
}

template <typename E>
void expect_refused(const std::string& text, const std::string& field) {
  try {
    parse_sky_json(text, "hostile.json");
    ADD_FAILURE() << "accepted; expected a refusal naming " << field;
  } catch (const E& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.rfind("hostile.json: ", 0), 0u) << what;
    EXPECT_NE(what.find(field), std::string::npos) << "'" << what << "' does not name " << field;
  } catch (const std::exception& e) {
    ADD_FAILURE() << "wrong exception type: " << e.what();
  }
}

TEST(SkyJson, HostileFilesAreRefusedNamingTheField) {
  ASSERT_NO_THROW(parse_sky_json(good().dump(), "good.json"));
  auto with = [](auto edit) {
    ordered_json j = good();
    edit(j);
    return j.dump();
  };
  expect_refused<ParseError>(with([](ordered_json& j) { j.erase("sun"); }), "sun is missing");
  expect_refused<ParseError>(with([](ordered_json& j) { j["sun"].erase("visible"); }), "sun.visible is missing");
  expect_refused<ParseError>(with([](ordered_json& j) { j["sun"]["visible"] = "yes"; }), "sun.visible must be true or false");
  expect_refused<ParseError>(with([](ordered_json& j) { j["sun"] = 1; }), "sun must be an object");
  expect_refused<ParseError>(with([](ordered_json& j) { j["sun"].erase("dir_enu"); }), "sun.dir_enu is missing");
  expect_refused<ParseError>(with([](ordered_json& j) { j["sun"]["dir_enu"] = {0, 1}; }), "sun.dir_enu must be an array of 3");
  expect_refused<InvalidArgument>(with([](ordered_json& j) { j["sun"]["dir_enu"] = {0, 0, 2}; }), "sun.dir_enu must be a unit");
  expect_refused<InvalidArgument>(with([](ordered_json& j) { j["sun"]["illuminance"] = -1; }), "sun.illuminance");
  expect_refused<ParseError>(with([](ordered_json& j) { j["format_version"] = 99; }),
                             "format_version 99 is newer than this skyshade reads (it reads format_version 1)");
  expect_refused<ParseError>(with([](ordered_json& j) { j["format_version"] = 0; }), "format_version 0");
  expect_refused<ParseError>(with([](ordered_json& j) { j["format_version"] = "1"; }), "format_version must be an integer");
  expect_refused<ParseError>(with([](ordered_json& j) { j.erase("format_version"); }), "format_version is missing");
  expect_refused<ParseError>(with([](ordered_json& j) { j["format"] = "skyshade-sky-truth"; }), "format must be");
  expect_refused<ParseError>(with([](ordered_json& j) { j.erase("format"); }), "format is missing");
  expect_refused<ParseError>(with([](ordered_json& j) { j["dome"] = 8; }), "dome must be");
  expect_refused<InvalidArgument>(with([](ordered_json& j) { j.erase("cells"); j["dome"] = "hexagon:3"; }), "dome");
  expect_refused<ParseError>(with([](ordered_json& j) { j.erase("cells"); j["dome"] = "geodesic:2"; }), "S_rgb has 6 entries but dome geodesic:2");
  // Non-finite S: JSON has no NaN or infinity; what writers make of them (null; 1e999, which
  // nlohmann refuses as an overflow) is refused too. A non-finite value in a Sky is refused by
  // validate() (the writer's test below).
  expect_refused<ParseError>(with([](ordered_json& j) { j["S_rgb"][1][1] = nullptr; }), "S_rgb[1][1] must be a number, got null");
  {
    std::string text = good().dump();
    const std::string first = "[1.0,2.0,3.0]";
    text.replace(text.find(first), first.size(), "[1.0,1e999,3.0]");
    expect_refused<ParseError>(text, "1e999");
  }
  expect_refused<InvalidArgument>(with([](ordered_json& j) { j["S_rgb"][2][0] = -3; }), "S_rgb[2][0]");
  expect_refused<ParseError>(with([](ordered_json& j) { j["S_rgb"][2] = {1, 2}; }), "S_rgb[2] must be an array of 3");
  expect_refused<ParseError>(with([](ordered_json& j) { j["S_rgb"] = "lots"; }), "S_rgb must be an array");
  expect_refused<ParseError>(with([](ordered_json& j) { j["cells"].erase(0); }), "cells has 5 entries but S_rgb has 6");
  expect_refused<ParseError>(with([](ordered_json& j) { j["cells"][2].erase("solid_angle_sr"); }), "cells[2].solid_angle_sr is missing");
  expect_refused<InvalidArgument>(with([](ordered_json& j) { j["cells"][2]["dir_enu"] = {1, 1, 0}; }), "cells[2].dir_enu is not a unit");
  expect_refused<ParseError>(with([](ordered_json& j) { j["cells"][3] = {1, 0, 0}; }), "cells[3] must be an object");
  expect_refused<ParseError>(with([](ordered_json& j) { j["S"] = {1, 2, 3}; }), "S has 3 entries but S_rgb has 6");
  expect_refused<ParseError>(with([](ordered_json& j) { j["coverage"] = {1, 1, 1, 1, 1}; }), "coverage has 5 entries");
  expect_refused<InvalidArgument>(with([](ordered_json& j) { j["coverage"] = {1, 1, 1, 1, 1, -0.5}; }), "coverage[5]");
  expect_refused<ParseError>(with([](ordered_json& j) { j["sh9"] = ordered_json::array({{1, 1, 1}}); }), "sh9 must be an array of 9");
  expect_refused<ParseError>(with([](ordered_json& j) {
    j["sh9"] = ordered_json::array();
    for (int k = 0; k < 9; ++k) j["sh9"].push_back({0, 0, 0});
    j["sh9"][4] = {0, "x", 0};
  }), "sh9[4][1] must be a number");
  expect_refused<ParseError>(with([](ordered_json& j) { j["sun"]["pixels"] = -3; }), "sun.pixels must be a count");
  expect_refused<ParseError>(with([](ordered_json& j) { j["horizontal_illuminance_lux"] = "bright"; }), "horizontal_illuminance_lux");
  expect_refused<ParseError>("{not json", "not JSON");
  expect_refused<ParseError>("[1, 2]", "must be a JSON object");
  EXPECT_THROW(read_sky_json("/nonexistent/sky.json"), IoError);
  // An invisible sun needs no direction; its dir_enu, when given, is still type-checked.
  EXPECT_NO_THROW(parse_sky_json(with([](ordered_json& j) { j["sun"] = {{"visible", false}}; }), "x"));
  expect_refused<ParseError>(with([](ordered_json& j) { j["sun"] = {{"visible", false}, {"dir_enu", "up"}}; }), "sun.dir_enu");
}

TEST(SkyJson, ExtraMembersAreAddedNeverReplaceTheSkysOwn) {
  const Dome dome = Dome::geodesic(1);
  const Sky sky = sky_of(measurement(dome, true), dome);
  const std::string text = format_sky_json(sky, R"({"sun": {"spa": {"azimuth_deg": 12}}, "timings_ms": {"total": 3}})");
  const auto j = nlohmann::json::parse(text);
  EXPECT_EQ(j["sun"]["spa"]["azimuth_deg"], 12);
  EXPECT_EQ(j["sun"]["illuminance"], sky.sun.illuminance_lux);
  EXPECT_EQ(j["timings_ms"]["total"], 3);
  EXPECT_TRUE(parse_sky_json(text, "x") == sky) << "extras are ignored on reading";
  EXPECT_THROW(format_sky_json(sky, R"({"S": [1]})"), InvalidArgument);
  EXPECT_THROW(format_sky_json(sky, R"({"sun": {"visible": false}})"), InvalidArgument);
  EXPECT_THROW(format_sky_json(sky, "[1]"), InvalidArgument);
  Sky bad = sky;
  bad.S_rgb[0].x() = std::numeric_limits<double>::infinity();
  EXPECT_THROW(format_sky_json(bad), InvalidArgument) << "the writer validates: JSON would say null";
}

TEST(Sh9, ConstantsAreTheExactExpressions) {
  const double pi = std::numbers::pi;
  const auto z = sh9_basis({0, 0, 1}), x = sh9_basis({1, 0, 0});
  EXPECT_DOUBLE_EQ(z[0], 0.5 * std::sqrt(1 / pi));
  EXPECT_DOUBLE_EQ(z[2], std::sqrt(3 / (4 * pi)));
  EXPECT_DOUBLE_EQ(z[6], 2 * 0.25 * std::sqrt(5 / pi));
  EXPECT_DOUBLE_EQ(x[8], 0.25 * std::sqrt(15 / pi));
  const auto d = sh9_basis(Vector3d(1, 1, 0) / std::sqrt(2.0));
  EXPECT_DOUBLE_EQ(d[4], 0.5 * std::sqrt(15 / pi) * 0.5);
  // The 6-digit values luminance used before: within 2e-6 relative.
  for (const auto& [exact, six] : {std::pair{z[0], 0.282095}, std::pair{z[2], 0.488603}, std::pair{2 * d[4], 1.092548},
                                   std::pair{z[6] / 2, 0.315392}, std::pair{x[8], 0.546274}})
    EXPECT_NEAR(exact / six - 1, 0, 2e-6);
  // A constant radiance L over the sphere: c_0 = sqrt(4 pi) L, irradiance pi L.
  Sh9Rgb c = zero_sh9();
  c[0] = Vector3d::Constant(std::sqrt(4 * pi) * 10);
  EXPECT_NEAR(sh9_irradiance(c, Vector3d(0.6, 0, 0.8)).x(), 10 * pi, 1e-12);
  EXPECT_THROW(sh9_project_points({Vector3d::UnitZ()}, {}), InvalidArgument);
}

}  // namespace
}  // namespace skyshade::luminance
