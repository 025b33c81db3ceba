#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "skyshade/error.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/runtime/scene.hpp"

namespace skyshade::runtime {
namespace {

TEST(Obj, FanTriangulatesAndResolvesNegativeIndices) {
  const std::string text =
      "# a quad and a pentagon\n"
      "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0   # trailing comment\n"
      "vt 0 0\nvn 0 0 1\ng group\n"
      "f 1/1/1 2/1/1 3//1 4\n"
      "v 0 0 1\nv 1 0 1\nv 1 1 1\nv 0.5 1.5 1\nv 0 1 1\n"
      "f -5 -4 -3 -2 -1\r\n";
  ObjStats st;
  const Mesh m = parse_obj(text, "mem.obj", &st);
  EXPECT_EQ(m.vertices.size(), 9u);
  EXPECT_EQ(st.faces, 2u);
  EXPECT_EQ(m.triangles.size(), 2u + 3u);
  EXPECT_EQ(st.lines_ignored, 3u);
  EXPECT_EQ(m.triangles[2], (std::array<std::uint32_t, 3>{4, 5, 6}));
  EXPECT_EQ(m.triangles[4], (std::array<std::uint32_t, 3>{4, 7, 8}));
}

TEST(Obj, HomogeneousWAndVertexColours) {
  const Mesh m = parse_obj("v 2 4 6 2\nv 1 0 0 0.5 0.5 0.5\nv 0 1 0 1 0 0 1\nf 1 2 3\n", "c.obj");
  ASSERT_EQ(m.vertices.size(), 3u);
  EXPECT_EQ(m.vertices[0], Eigen::Vector3f(1, 2, 3)) << "w divides";
  EXPECT_EQ(m.vertices[1], Eigen::Vector3f(1, 0, 0)) << "colours are ignored";
  EXPECT_THROW(parse_obj("v 1 2 3 4 5\n", "c.obj"), ParseError);
  EXPECT_THROW(parse_obj("v 1 2 3 0\n", "c.obj"), ParseError);
}

TEST(Obj, DropsAndCountsDegenerateTriangles) {
  ObjStats st;
  const Mesh m = parse_obj("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\nf 1 1 4\n", "d.obj", &st);
  EXPECT_EQ(m.triangles.size(), 1u);
  EXPECT_EQ(st.degenerate_dropped, 2u);
}

TEST(Obj, RefusesBadInputNamingFileAndLine) {
  const auto message = [](const std::string& text) {
    try {
      parse_obj(text, "bad.obj");
    } catch (const ParseError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message("v 0 0 0\nv nan 0 0\n").find("bad.obj:2:"), std::string::npos);
  EXPECT_NE(message("v 0 0 0\nv 1 0 0\nv 0 inf 0\n").find("bad.obj:3:"), std::string::npos);
  EXPECT_NE(message("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").find("bad.obj:4: face index 4 out of range"),
            std::string::npos);
  EXPECT_NE(message("v 0 0 0\nf -2 1 1\n").find("out of range"), std::string::npos);
  EXPECT_NE(message("v 0 0 0\nv 1 0 0\nf 1 2\n").find("bad.obj:3:"), std::string::npos);
  EXPECT_NE(message("v 0 0\n").find("bad.obj:1:"), std::string::npos);
  EXPECT_NE(message("v 0 0 0\nf 0 1 1\n").find("bad face index"), std::string::npos);
  EXPECT_THROW(read_obj("/nonexistent/model.obj"), IoError);
}

TEST(Obj, WriteReadRoundTrip) {
  const Mesh m = procedural_pagoda();
  const std::string path = (std::filesystem::temp_directory_path() / "skyshade_test_pagoda.obj").string();
  write_obj(path, m);
  ObjStats st;
  const Mesh back = read_obj(path, &st);
  EXPECT_EQ(back.triangles.size(), m.triangles.size());
  EXPECT_EQ(st.degenerate_dropped, 0u);
  std::filesystem::remove(path);
}

TEST(Pagoda, FewThousandTrianglesStandingOnTheGround) {
  const Mesh m = procedural_pagoda();
  EXPECT_GT(m.triangles.size(), 2000u);
  EXPECT_LT(m.triangles.size(), 10000u);
  Eigen::Vector3d lo, hi;
  m.bounds(lo, hi);
  EXPECT_NEAR(lo.z(), 0, 1e-6);
  EXPECT_GT(hi.z(), 15);
  PagodaOptions bad;
  bad.storeys = 0;
  EXPECT_THROW(procedural_pagoda(bad), InvalidArgument);
}

const char* kScene = R"({
  "format": "skyshade-scene", "format_version": 1,
  "model": "procedural:pagoda",
  "T_enu_model": {"rotation_rt": [0, 0, 1.5707963267948966], "translation_m": [10, 0, 0]},
  "planes": [{"name": "ground", "origin_enu": [-20, -20, 0], "u_axis": [1, 0, 0], "v_axis": [0, 1, 0],
              "size_m": [40, 40], "texel_m": 0.25},
             {"name": "wall", "origin_enu": [-20, 15, 0], "u_axis": [1, 0, 0], "v_axis": [0, 0, 1],
              "size_m": [40, 10], "texel_m": 0.25}]
})";

TEST(SceneFile, ParsesPlanesAndRtPlacement) {
  const Scene s = parse_scene(kScene, ".", "scene.json");
  ASSERT_EQ(s.planes.size(), 2u);
  EXPECT_EQ(s.planes[1].normal(), Eigen::Vector3d(0, -1, 0));
  const Eigen::Vector4d p = s.T_enu_model * Eigen::Vector4d(1, 0, 0, 1);
  EXPECT_NEAR(p.x(), 10, 1e-12);
  EXPECT_NEAR(p.y(), 1, 1e-12);
}

TEST(SceneFile, MatrixPlacementAndObjRelativeToTheFile) {
  const auto dir = std::filesystem::temp_directory_path() / "skyshade_scene_test";
  std::filesystem::create_directories(dir);
  write_obj((dir / "box.obj").string(), box_mesh({0, 0, 0}, {1, 1, 1}));
  std::ofstream(dir / "scene.json") << R"({"format": "skyshade-scene", "format_version": 1, "model": "box.obj",
    "T_enu_model": [1,0,0,5, 0,1,0,0, 0,0,1,0, 0,0,0,1], "proxy": "box.obj",
    "planes": [{"name": "g", "origin_enu": [0,0,0], "u_axis": [1,0,0], "v_axis": [0,1,0], "size_m": [4,4], "texel_m": 0.5}]})";
  const Scene s = read_scene((dir / "scene.json").string());
  EXPECT_EQ(s.model.triangles.size(), 12u);
  EXPECT_EQ(s.proxy_enu.triangles.size(), 12u);
  EXPECT_DOUBLE_EQ(s.T_enu_model(0, 3), 5);
  std::filesystem::remove_all(dir);
}

TEST(SceneFile, RefusesMalformedScenes) {
  EXPECT_THROW(parse_scene("{", ".", "s.json"), ParseError);
  EXPECT_THROW(parse_scene(R"({"format": "other"})", ".", "s.json"), ParseError);
  std::string no_planes = kScene;
  no_planes = no_planes.substr(0, no_planes.find("\"planes\"")) + "\"planes\": []}";
  EXPECT_THROW(parse_scene(no_planes, ".", "s.json"), InvalidArgument);
  std::string zero = kScene;
  zero.replace(zero.find("[40, 10]"), 8, "[0, 10]");
  EXPECT_THROW(parse_scene(zero, ".", "s.json"), InvalidArgument) << "zero-area plane";
  std::string dup = kScene;
  dup.replace(dup.find("\"wall\""), 6, "\"ground\"");
  EXPECT_THROW(parse_scene(dup, ".", "s.json"), InvalidArgument);
  std::string missing = kScene;
  missing.replace(missing.find("procedural:pagoda"), 17, "missing_file.obj");
  EXPECT_THROW(parse_scene(missing, "/nonexistent", "s.json"), IoError);
}

TEST(SceneFile, RefusesAPlacementBeyondTheSite) {
  // Issue 28: a translation of 1e300 m or a scale of 1e200 overflowed the float vertices and
  // Embree's check said "non-finite vertices"; the placement is now named.
  for (const auto& [from, to] : {std::pair<std::string, std::string>{"[10, 0, 0]", "[1e300, 0, 0]"},
                                 {"[10, 0, 0]", "[2e5, 0, 0]"},
                                 {"\"translation_m\": [10, 0, 0]", "\"translation_m\": [10, 0, 0], \"scale\": 1e200"}}) {
    SCOPED_TRACE(to);
    std::string text = kScene;
    text.replace(text.find(from), from.size(), to);
    try {
      parse_scene(text, ".", "s.json");
      ADD_FAILURE() << "accepted";
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find("T_enu_model places the model up to"), std::string::npos) << e.what();
    }
  }
}

TEST(SceneFile, RefusesAModelThatCastsNothing) {
  // Issue 28: an empty, comment-only, binary or directory model baked a basis with 0 triangles.
  const auto dir = std::filesystem::temp_directory_path() / "skyshade_scene_empty_model";
  std::filesystem::create_directories(dir / "folder.obj");
  std::ofstream(dir / "empty.obj") << "";
  std::ofstream(dir / "comments.obj") << "# only a comment\nv 0 0 0\n";
  std::ofstream(dir / "binary.obj") << std::string("\x7f" "ELF\0\0\x01 v 1 2 3", 16);
  std::ofstream(dir / "flat.obj") << "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n";  // degenerate only
  for (const char* name : {"empty.obj", "comments.obj", "binary.obj", "flat.obj", "folder.obj"}) {
    SCOPED_TRACE(name);
    std::string text = kScene;
    text.replace(text.find("procedural:pagoda"), 17, name);
    try {
      parse_scene(text, dir.string(), "s.json");
      ADD_FAILURE() << "accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(name), std::string::npos) << e.what();
    }
  }
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace skyshade::runtime
