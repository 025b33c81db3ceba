// glTF 2.0 models (runtime/gltf_mesh): the fixture building (fixtures/gltf-building, made by
// make_building.py) read through its node tree with hand-computed bounds and per-triangle
// albedo, rendered with its materials; and one hostile file per failure class, each made from
// the good one by changing its JSON or its bytes.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>

#include "skyshade/error.hpp"
#include "skyshade/runtime/compositor.hpp"
#include "skyshade/runtime/gltf_mesh.hpp"
#include "skyshade/runtime/mesh.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/runtime/shading.hpp"

#include "gl_test_support.hpp"

namespace skyshade::runtime {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

const std::string kDir = std::string(SKYSHADE_FIXTURES_DIR) + "/gltf-building";

std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

void spit(const std::string& path, const std::string& bytes) {
  std::ofstream f(path, std::ios::binary);
  f << bytes;
}

// A scratch folder holding a copy of the fixture's .gltf + .bin, to break one thing at a time.
struct Scratch {
  fs::path dir;
  json gltf;
  std::string bin;
  Scratch() {
    dir = fs::temp_directory_path() / ("skyshade_gltf_" + std::to_string(::getpid()) + "_" +
                                       ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir / "sub");
    gltf = json::parse(slurp(kDir + "/house.gltf"));
    bin = slurp(kDir + "/house.bin");
  }
  ~Scratch() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
  // Writes the (edited) JSON and bin; returns the .gltf's path.
  std::string write(const std::string& name = "house.gltf") const {
    spit((dir / name).string(), gltf.dump());
    spit((dir / "house.bin").string(), bin);
    return (dir / name).string();
  }
  // The bytes of accessor a's first element in the bin.
  std::size_t offset_of(int accessor) const {
    const json& a = gltf["accessors"][static_cast<std::size_t>(accessor)];
    const json& v = gltf["bufferViews"][a["bufferView"].get<std::size_t>()];
    return v.value("byteOffset", std::size_t{0}) + a.value("byteOffset", std::size_t{0});
  }
};

// The message of the error read_gltf throws for `path`, checked to name the file.
template <typename E>
std::string refusal(const std::string& path, const GltfOptions& o = {}) {
  try {
    read_gltf(path, o);
  } catch (const E& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(path), std::string::npos) << "the message does not name the file: " << what;
    return what;
  } catch (const std::exception& e) {
    ADD_FAILURE() << "wrong exception type: " << e.what();
    return e.what();
  }
  ADD_FAILURE() << path << " was read, not refused";
  return {};
}

// The refusal names the file (refusal<E>) and holds `words`.
#define EXPECT_REFUSED(E, path, words, ...)                                   \
  do {                                                                        \
    const std::string what_ = refusal<E>(path, ##__VA_ARGS__);                \
    EXPECT_NE(what_.find(words), std::string::npos) << "message: " << what_; \
  } while (0)

bool near(const Eigen::Vector3f& a, const Eigen::Vector3f& b, float tol = 1e-6f) { return (a - b).cwiseAbs().maxCoeff() <= tol; }

double srgb_to_linear(double v) { return v <= 0.04045 ? v / 12.92 : std::pow((v + 0.055) / 1.055, 2.4); }
double linear_to_srgb(double v) { return v <= 0.0031308 ? 12.92 * v : 1.055 * std::pow(v, 1 / 2.4) - 0.055; }

const Eigen::Vector3f kPlaster(0.8f, 0.7f, 0.5f), kRoof(0.55f, 0.12f, 0.08f);

// The door texture's pixels (make_building.py DOOR_PIXELS), decoded and averaged, x its factor 0.9.
Eigen::Vector3f door_albedo() {
  const int px[4][3] = {{200, 120, 40}, {180, 100, 30}, {120, 60, 20}, {90, 50, 10}};
  Eigen::Vector3d m = Eigen::Vector3d::Zero();
  for (const auto& p : px)
    for (int c = 0; c < 3; ++c) m[c] += srgb_to_linear(p[c] / 255.0) / 4;
  return (0.9 * m).cast<float>();
}

std::size_t count_albedo(const Mesh& m, const Eigen::Vector3f& a) {
  std::size_t n = 0;
  for (const auto& v : m.albedo_rgb) n += near(v, a, 1e-6f);
  return n;
}

Eigen::AlignedBox3d box_of(const Mesh& m, const Eigen::Vector3f& albedo) {
  Eigen::AlignedBox3d b;
  for (std::size_t t = 0; t < m.triangles.size(); ++t)
    if (near(m.albedo_rgb[t], albedo))
      for (auto i : m.triangles[t]) b.extend(m.vertices[i].cast<double>());
  return b;
}

Eigen::Vector3d face_normal(const Mesh& m, std::size_t t) {
  const Eigen::Vector3d a = m.vertices[m.triangles[t][0]].cast<double>(), b = m.vertices[m.triangles[t][1]].cast<double>(),
                        c = m.vertices[m.triangles[t][2]].cast<double>();
  return (b - a).cross(c - a).normalized();
}

TEST(GltfAxes, YUpBecomesZUpAndTheFrontFacesSouth) {
  const Eigen::Matrix4d T = T_model_gltf();
  EXPECT_TRUE((T * Eigen::Vector4d(0, 1, 0, 1)).isApprox(Eigen::Vector4d(0, 0, 1, 1)));   // up
  EXPECT_TRUE((T * Eigen::Vector4d(0, 0, 1, 1)).isApprox(Eigen::Vector4d(0, -1, 0, 1)));  // front -> -y
  EXPECT_TRUE((T * Eigen::Vector4d(1, 0, 0, 1)).isApprox(Eigen::Vector4d(1, 0, 0, 1)));
  const double det = T.topLeftCorner<3, 3>().determinant();
  EXPECT_NEAR(det, 1, 1e-15);  // a rotation: handedness kept
}

// The default scene (1, "site"; scene 0 is a decoy far away): house (T, R 90 deg about y) ->
// walls, roof (matrix, up 3 m) -> chimney (T then S), door. Bounds by hand in glTF:
// x [-4.5, 4.5], y [0, 5.5], z [-3.5, 3.5]; turned 90 deg about y (x' = z, z' = -x) and moved
// by (10, 0, -5): x' [6.5, 13.5], z' [-9.5, -0.5]; into the model frame (x, -z', y).
TEST(GltfBuilding, ReadsTheDefaultSceneThroughTheNodeTree) {
  for (const std::string name : {"house.gltf", "house.glb"}) {
    SCOPED_TRACE(name);
    MeshStats st;
    const Mesh m = read_gltf(kDir + "/" + name, {}, &st);
    EXPECT_EQ(st.format, name == "house.glb" ? "glb" : "gltf");
    EXPECT_EQ(m.triangles.size(), 12u + 8u + 12u + 2u);
    EXPECT_EQ(st.triangles, m.triangles.size());
    EXPECT_EQ(st.degenerate_dropped, 0u);
    EXPECT_EQ(st.scene, 1);
    EXPECT_EQ(st.nodes, 5u);
    EXPECT_EQ(st.primitives, 4u);
    EXPECT_EQ(st.materials, 3u);
    EXPECT_EQ(st.textures_averaged, 1u);
    EXPECT_EQ(st.textures_ignored, 0u);
    ASSERT_EQ(m.albedo_rgb.size(), m.triangles.size());
    const Eigen::AlignedBox3d b = bounding_box(m);
    EXPECT_TRUE(b.min().isApprox(Eigen::Vector3d(6.5, 0.5, 0), 1e-6)) << b.min().transpose();
    EXPECT_TRUE(b.max().isApprox(Eigen::Vector3d(13.5, 9.5, 5.5), 1e-6)) << b.max().transpose();
    // The chimney (no material): glTF x [1.7, 2.3], y [3.5, 5.5], z [-1.8, -1.2] (scaled, then
    // moved, under the roof's matrix) -> model x [8.2, 8.8], y [6.7, 7.3], z [3.5, 5.5].
    const Eigen::AlignedBox3d c = box_of(m, kAlbedoUnset);
    EXPECT_TRUE(c.min().isApprox(Eigen::Vector3d(8.2, 6.7, 3.5), 1e-6)) << c.min().transpose();
    EXPECT_TRUE(c.max().isApprox(Eigen::Vector3d(8.8, 7.3, 5.5), 1e-6)) << c.max().transpose();
  }
}

TEST(GltfBuilding, EachTriangleCarriesItsMaterialsBaseColour) {
  const Mesh m = read_gltf(kDir + "/house.gltf");
  EXPECT_EQ(count_albedo(m, kPlaster), 12u);
  EXPECT_EQ(count_albedo(m, kRoof), 8u);
  EXPECT_EQ(count_albedo(m, kAlbedoUnset), 12u);  // the chimney: the renderer's default applies
  EXPECT_EQ(count_albedo(m, door_albedo()), 2u) << door_albedo().transpose();
  for (std::size_t t = 0; t < m.triangles.size(); ++t)
    if (m.albedo_rgb[t] == kAlbedoUnset) {
      EXPECT_EQ(m.albedo(t, 0.6f), Eigen::Vector3f::Constant(0.6f));
    }
  // The door (glTF +z, the house's front) faces east after the house's turn: winding kept.
  for (std::size_t t = 0; t < m.triangles.size(); ++t)
    if (near(m.albedo_rgb[t], door_albedo())) {
      EXPECT_TRUE(face_normal(m, t).isApprox(Eigen::Vector3d::UnitX(), 1e-6));
    }
  // The walls' faces point out of the walls' box.
  const Eigen::Vector3d centre = box_of(m, kPlaster).center();
  for (std::size_t t = 0; t < m.triangles.size(); ++t)
    if (near(m.albedo_rgb[t], kPlaster)) {
      EXPECT_GT(face_normal(m, t).dot(m.vertices[m.triangles[t][0]].cast<double>() - centre), 0);
    }
}

TEST(GltfBuilding, BinaryAndTextAreTheSameModel) {
  const Mesh a = read_gltf(kDir + "/house.gltf"), b = read_gltf(kDir + "/house.glb");
  ASSERT_EQ(a.vertices.size(), b.vertices.size());
  EXPECT_EQ(a.triangles, b.triangles);
  for (std::size_t k = 0; k < a.vertices.size(); ++k) EXPECT_EQ(a.vertices[k], b.vertices[k]);
  for (std::size_t k = 0; k < a.albedo_rgb.size(); ++k) EXPECT_EQ(a.albedo_rgb[k], b.albedo_rgb[k]);
}

TEST(GltfBuilding, TheSceneFilePutsItInEnuWithTEnuModelOnTop) {
  const Scene s = read_scene(kDir + "/scene.json");
  EXPECT_EQ(s.model_stats.format, "glb");
  EXPECT_TRUE(s.model.has_albedo());
  const Mesh enu = s.model_enu();
  EXPECT_EQ(enu.albedo_rgb, s.model.albedo_rgb);
  const Eigen::AlignedBox3d b = bounding_box(enu);
  EXPECT_TRUE(b.min().isApprox(Eigen::Vector3d(-3.5, 5.5, 0), 1e-6)) << b.min().transpose();
  EXPECT_TRUE(b.max().isApprox(Eigen::Vector3d(3.5, 14.5, 5.5), 1e-6)) << b.max().transpose();
}

TEST(GltfBuilding, WithoutADefaultSceneSceneZeroIsRead) {
  Scratch s;
  s.gltf.erase("scene");  // scene 0 is the decoy: the walls alone, 1 km along glTF x
  MeshStats st;
  const Mesh m = read_gltf(s.write(), {}, &st);
  EXPECT_EQ(st.scene, 0);
  EXPECT_EQ(m.triangles.size(), 12u);
  const Eigen::AlignedBox3d b = bounding_box(m);
  EXPECT_TRUE(b.min().isApprox(Eigen::Vector3d(996, -3, 0), 1e-6)) << b.min().transpose();
  EXPECT_TRUE(b.max().isApprox(Eigen::Vector3d(1004, 3, 3), 1e-6)) << b.max().transpose();
  s.gltf.erase("scenes");
  EXPECT_REFUSED(ParseError, s.write(), "no scene");
}

TEST(GltfBuilding, ReadModelPicksTheReaderByExtension) {
  EXPECT_EQ(read_model(kDir + "/house.glb").triangles.size(), 34u);
  Scratch s;
  write_obj((s.dir / "tri.OBJ").string(), box_mesh({0, 0, 0}, {1, 1, 1}));
  MeshStats st;
  EXPECT_EQ(read_model((s.dir / "tri.OBJ").string(), &st).triangles.size(), 12u);
  EXPECT_EQ(st.format, "obj");
  EXPECT_THROW(read_model((s.dir / "model.fbx").string()), InvalidArgument);
}

TEST(GltfBuilding, MirroringNodeKeepsFacesOutward) {
  Scratch s;
  s.gltf["nodes"][0]["scale"] = json::array({-1, 1, 1});
  const Mesh m = read_gltf(s.write());
  const Eigen::Vector3d centre = box_of(m, kPlaster).center();
  std::size_t walls = 0;
  for (std::size_t t = 0; t < m.triangles.size(); ++t)
    if (near(m.albedo_rgb[t], kPlaster)) {
      ++walls;
      EXPECT_GT(face_normal(m, t).dot(m.vertices[m.triangles[t][0]].cast<double>() - centre), 0);
    }
  EXPECT_EQ(walls, 12u);
}

TEST(GltfModes, StripsAndFansAreTriangulatedPointsAndLinesRefusedByName) {
  Scratch s;
  s.gltf["meshes"][3]["primitives"][0]["mode"] = 6;  // the door's 6 indices as a fan: 4 triangles
  MeshStats st;
  Mesh m = read_gltf(s.write(), {}, &st);
  EXPECT_EQ(st.degenerate_dropped + count_albedo(m, door_albedo()), 4u);
  s.gltf["meshes"][3]["primitives"][0]["mode"] = 5;  // as a strip: 4 triangles
  m = read_gltf(s.write(), {}, &st);
  EXPECT_EQ(st.degenerate_dropped + count_albedo(m, door_albedo()), 4u);
  for (const auto& [mode, name] : std::vector<std::pair<int, std::string>>{{0, "POINTS"}, {1, "LINES"}, {2, "LINE_LOOP"}, {3, "LINE_STRIP"}}) {
    s.gltf["meshes"][3]["primitives"][0]["mode"] = mode;
    EXPECT_REFUSED(ParseError, s.write(), "mode " + name);
  }
}

TEST(MeshAlbedo, AppendAndTheDegenerateDropKeepTrianglesAndAlbedoAligned) {
  Mesh a = box_mesh({0, 0, 0}, {1, 1, 1});
  Mesh b = box_mesh({2, 0, 0}, {3, 1, 1});
  b.albedo_rgb.assign(b.triangles.size(), Eigen::Vector3f(0.1f, 0.2f, 0.3f));
  a.append(b);
  ASSERT_EQ(a.albedo_rgb.size(), 24u);
  EXPECT_EQ(a.albedo(0, 0.6f), Eigen::Vector3f::Constant(0.6f));
  EXPECT_EQ(a.albedo(23, 0.6f), Eigen::Vector3f(0.1f, 0.2f, 0.3f));
  a.triangles[0] = {0, 0, 1};  // degenerate
  a.albedo_rgb[1] = Eigen::Vector3f(0.9f, 0.9f, 0.9f);
  EXPECT_EQ(drop_degenerate(a), 1u);
  ASSERT_EQ(a.albedo_rgb.size(), 23u);
  EXPECT_EQ(a.albedo_rgb[0], Eigen::Vector3f(0.9f, 0.9f, 0.9f));
}

// ---- hostile files: each refused with the file and the reason.

TEST(GltfHostile, MissingOrEscapingBuffersAreRefused) {
  Scratch s;
  const std::string path = s.write();
  fs::remove(s.dir / "house.bin");
  EXPECT_REFUSED(IoError, path, "house.bin");
  s.gltf["buffers"][0]["uri"] = "../../../../../../../../etc/passwd";
  EXPECT_REFUSED(IoError, s.write(), "outside the model's folder");
  s.gltf["buffers"][0]["uri"] = "%2e%2e/%2e%2e/etc/passwd";  // tinygltf URL-decodes
  EXPECT_REFUSED(IoError, s.write(), "outside the model's folder");
  fs::create_symlink("/etc/passwd", s.dir / "link.bin");
  s.gltf["buffers"][0]["uri"] = "link.bin";
  EXPECT_REFUSED(IoError, s.write(), "outside the model's folder");
  // A subfolder is inside.
  spit((s.dir / "sub" / "house.bin").string(), s.bin);
  s.gltf["buffers"][0]["uri"] = "sub/house.bin";
  EXPECT_EQ(read_gltf(s.write()).triangles.size(), 34u);
}

TEST(GltfHostile, BuffersOfTheWrongSizeAreRefused) {
  Scratch s;
  s.gltf["buffers"][0]["byteLength"] = std::uint64_t{2147483648};  // claims 2 GiB: tinygltf compares with the file
  EXPECT_REFUSED(ParseError, s.write(), "size mismatch");
  s.gltf["buffers"][0]["byteLength"] = s.bin.size();
  s.bin.resize(s.bin.size() - 4);  // the file shorter than its byteLength
  EXPECT_REFUSED(ParseError, s.write(), "size mismatch");
}

TEST(GltfHostile, AccessorsAndViewsBeyondTheirBuffersAreRefused) {
  {
    Scratch s;
    s.gltf["accessors"][0]["count"] = 100000;
    EXPECT_REFUSED(ParseError, s.write(), "do not fit");
  }
  {
    Scratch s;
    s.gltf["accessors"][0]["byteOffset"] = 4096;
    EXPECT_REFUSED(ParseError, s.write(), "do not fit");
  }
  {
    Scratch s;
    s.gltf["bufferViews"][0]["byteLength"] = 1000000;
    EXPECT_REFUSED(ParseError, s.write(), "beyond its buffer");
  }
  {
    Scratch s;
    s.gltf["meshes"][0]["primitives"][0]["indices"] = 77;
    EXPECT_REFUSED(ParseError, s.write(), "indices accessor out of bounds");  // tinygltf checks this one
  }
  {
    Scratch s;  // sparse accessors (not applied by tinygltf): refused, not misread
    s.gltf["accessors"][0]["sparse"] = json{{"count", 1}, {"indices", json{{"bufferView", 1}, {"componentType", 5123}}},
                                            {"values", json{{"bufferView", 0}}}};
    EXPECT_REFUSED(ParseError, s.write(), "sparse accessors are not supported");
  }
  {
    Scratch s;  // POSITION quantized (KHR_mesh_quantization's kind): refused, not misread
    s.gltf["accessors"][0]["componentType"] = 5123;
    s.gltf["accessors"][0]["normalized"] = true;
    EXPECT_REFUSED(ParseError, s.write(), "quantized");
  }
}

TEST(GltfHostile, IndicesBeyondTheVerticesAreRefused) {
  Scratch s;
  const int indices = s.gltf["meshes"][0]["primitives"][0]["indices"].get<int>();
  const std::uint16_t bad = 9999;
  std::memcpy(&s.bin[s.offset_of(indices) + 2 * 5], &bad, 2);
  const std::string what = refusal<ParseError>(s.write());
  EXPECT_NE(what.find("index 9999 at 5 beyond the 8 vertices"), std::string::npos) << what;
}

TEST(GltfHostile, NonFiniteVerticesAndTransformsAreRefused) {
  {
    Scratch s;
    const float nan = std::numeric_limits<float>::quiet_NaN();
    std::memcpy(&s.bin[s.offset_of(0) + 4], &nan, 4);
    EXPECT_REFUSED(ParseError, s.write(), "non-finite vertex 0");
  }
  {
    Scratch s;  // finite numbers whose product is not
    s.gltf["nodes"][3]["scale"] = json::array({1e300, 1, 1});
    s.gltf["nodes"][0]["scale"] = json::array({1e300, 1e300, 1e300});
    EXPECT_REFUSED(ParseError, s.write(), "beyond 1e30");
  }
  {
    Scratch s;
    s.gltf["nodes"][0]["rotation"] = json::array({0, 0, 0, 0});
    EXPECT_REFUSED(ParseError, s.write(), "quaternion of norm 0");
  }
  {
    Scratch s;
    s.gltf["nodes"][2]["matrix"][3] = 0.5;  // last row not 0 0 0 1
    EXPECT_REFUSED(ParseError, s.write(), "not affine");
  }
}

TEST(GltfHostile, NodeGraphsThatAreNotTreesAreRefused) {
  {
    Scratch s;  // chimney -> house: a cycle
    s.gltf["nodes"][3]["children"] = json::array({0});
    EXPECT_REFUSED(ParseError, s.write(), "a second time");
  }
  {
    Scratch s;  // the walls under the roof too: two parents
    s.gltf["nodes"][2]["children"].push_back(1);
    EXPECT_REFUSED(ParseError, s.write(), "names node 1 a second time");
  }
  {
    Scratch s;
    s.gltf["nodes"][0]["children"].push_back(42);
    EXPECT_REFUSED(ParseError, s.write(), "node 42, which does not exist");
  }
  {
    Scratch s;
    s.gltf["scene"] = 7;
    EXPECT_REFUSED(ParseError, s.write(), "scene 7 does not exist");
  }
  {
    Scratch s;  // a chain 200 000 nodes deep: no recursion to overflow
    json nodes = json::array();
    for (int k = 0; k < 200000; ++k) nodes.push_back(json{{"children", json::array({k + 1})}});
    nodes.push_back(json{{"mesh", 0}});
    s.gltf["nodes"] = nodes;
    s.gltf["scenes"] = json::array({json{{"nodes", json::array({0})}}});
    s.gltf["scene"] = 0;
    EXPECT_EQ(read_gltf(s.write()).triangles.size(), 12u);
  }
}

// tinygltf converts extras recursively: 10^5 nested arrays overflowed its stack (SEGV).
TEST(GltfHostile, DeeplyNestedJsonIsRefusedNotACrash) {
  Scratch s;
  json deep = json::array();
  for (int k = 0; k < 100; ++k) deep = json::array({deep});
  s.gltf["asset"]["extras"] = deep;  // 101 levels inside 2: fine
  EXPECT_EQ(read_gltf(s.write()).triangles.size(), 34u);
  std::string text = s.gltf.dump();
  const std::string nested = std::string(100000, '[') + std::string(100000, ']');
  text.insert(text.find('{') + 1, "\"extras\":" + nested + ",");
  spit((s.dir / "deep.gltf").string(), text);
  EXPECT_REFUSED(ParseError, (s.dir / "deep.gltf").string(), "nested deeper than 128 levels");
  // Brackets inside strings do not count.
  s.gltf["asset"]["extras"] = std::string(1000, '[');
  EXPECT_EQ(read_gltf(s.write()).triangles.size(), 34u);
}

TEST(GltfHostile, TriangleBombsAreRefusedBeforeReading) {
  {
    Scratch s;  // one accessor claiming 10^8 triangles (its bytes are not there)
    const int indices = s.gltf["meshes"][0]["primitives"][0]["indices"].get<int>();
    s.gltf["accessors"][static_cast<std::size_t>(indices)]["count"] = 300000000;
    EXPECT_REFUSED(InvalidArgument, s.write(), "more than 16777216 triangles");
  }
  {
    Scratch s;  // a real 10^4-triangle mesh instanced 10^4 times: 10^8 triangles from a 0.4 MB file
    const std::size_t at = s.bin.size();
    for (int k = 0; k < 30000; ++k) {
      const std::uint16_t i = static_cast<std::uint16_t>(k % 3 == 0 ? 0 : k % 3 == 1 ? 1 : 2);
      s.bin.append(reinterpret_cast<const char*>(&i), 2);
    }
    s.gltf["buffers"][0]["byteLength"] = s.bin.size();
    s.gltf["bufferViews"].push_back(json{{"buffer", 0}, {"byteOffset", at}, {"byteLength", 60000}});
    s.gltf["accessors"].push_back(
        json{{"bufferView", s.gltf["bufferViews"].size() - 1}, {"componentType", 5123}, {"count", 30000}, {"type", "SCALAR"}});
    json prim = json{{"attributes", json{{"POSITION", 0}}}, {"indices", s.gltf["accessors"].size() - 1}};
    s.gltf["meshes"].push_back(json{{"primitives", json::array({prim})}});
    json nodes = json::array(), roots = json::array();
    for (int k = 0; k < 10000; ++k) nodes.push_back(json{{"mesh", s.gltf["meshes"].size() - 1}}), roots.push_back(k);
    s.gltf["nodes"] = nodes;
    s.gltf["scenes"] = json::array({json{{"nodes", roots}}});
    s.gltf["scene"] = 0;
    const std::string what = refusal<InvalidArgument>(s.write());
    EXPECT_NE(what.find("10000 mesh instances"), std::string::npos) << what;
  }
  GltfOptions o;  // the cap is exact: the house's 34 triangles
  o.max_triangles = 33;
  EXPECT_REFUSED(InvalidArgument, kDir + "/house.glb", "more than 33 triangles", o);
  o.max_triangles = 34;
  EXPECT_EQ(read_gltf(kDir + "/house.glb", o).triangles.size(), 34u);
}

TEST(GltfHostile, MaterialsOutOfRangeAreRefused) {
  {
    Scratch s;
    s.gltf["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"] = json::array({1.5, 0, 0, 1});
    EXPECT_REFUSED(ParseError, s.write(), "baseColorFactor outside [0, 1]");
  }
  {
    Scratch s;
    s.gltf["meshes"][0]["primitives"][0]["material"] = 9;
    EXPECT_REFUSED(ParseError, s.write(), "material 9 does not exist");
  }
  {
    Scratch s;
    s.gltf["extensionsRequired"] = json::array({"KHR_draco_mesh_compression"});
    s.gltf["extensionsUsed"] = json::array({"KHR_draco_mesh_compression"});
    EXPECT_REFUSED(ParseError, s.write(), "KHR_draco_mesh_compression");
  }
}

std::string base64(const std::string& in) {
  static const char* k = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  for (std::size_t i = 0; i < in.size(); i += 3) {
    std::uint32_t v = static_cast<std::uint8_t>(in[i]) << 16;
    if (i + 1 < in.size()) v |= static_cast<std::uint32_t>(static_cast<std::uint8_t>(in[i + 1])) << 8;
    if (i + 2 < in.size()) v |= static_cast<std::uint8_t>(in[i + 2]);
    out += k[(v >> 18) & 63];
    out += k[(v >> 12) & 63];
    out += i + 1 < in.size() ? k[(v >> 6) & 63] : '=';
    out += i + 2 < in.size() ? k[v & 63] : '=';
  }
  return out;
}

TEST(GltfHostile, HugeOrUndecodableTexturesFallBackToTheFactor) {
  Scratch s;
  // A PNG header claiming 100000 x 100000 pixels (40 GB decoded): not decoded.
  std::string png("\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR", 16);
  for (std::uint32_t v : {100000u, 100000u})
    for (int b = 3; b >= 0; --b) png += static_cast<char>((v >> (8 * b)) & 0xFF);
  png += std::string("\x08\x02\0\0\0\0\0\0\0", 9);
  s.gltf["images"][0]["uri"] = "data:image/png;base64," + base64(png);
  MeshStats st;
  Mesh m = read_gltf(s.write(), {}, &st);
  EXPECT_EQ(st.textures_ignored, 1u);
  EXPECT_EQ(count_albedo(m, Eigen::Vector3f::Constant(0.9f)), 2u);  // the door's factor alone
  s.gltf["images"][0]["uri"] = "data:image/png;base64," + base64("GIF89a not a glTF image");
  m = read_gltf(s.write(), {}, &st);
  EXPECT_EQ(st.textures_ignored, 1u);
  s.gltf["images"][0]["uri"] = "../../../etc/passwd";  // an image URI may not leave the folder either
  EXPECT_REFUSED(IoError, s.write(), "outside the model's folder");
}

TEST(GltfHostile, FilesOverTheSizeCapAreRefused) {
  GltfOptions o;
  o.max_file_bytes = 1000;  // the .gltf is ~4 kB
  EXPECT_REFUSED(LimitExceeded, kDir + "/house.gltf", "1000", o);
  Scratch s;  // the .gltf fits, its .bin does not
  const std::string path = s.write();
  o.max_file_bytes = fs::file_size(path) + 100;
  EXPECT_THROW(read_gltf(path, o), IoError);
  EXPECT_THROW(GltfOptions{0}.validate(), InvalidArgument);
}

// The GLB container: our check ahead of tinygltf (which lets BIN end 8 bytes past the file).
TEST(GltfHostile, BrokenGlbContainersAreRefused) {
  const std::string good = slurp(kDir + "/house.glb");
  Scratch s;
  const auto put = [&](const std::string& bytes) {
    const std::string p = (s.dir / "bad.glb").string();
    spit(p, bytes);
    return p;
  };
  const auto le32 = [](std::string& b, std::size_t at, std::uint32_t v) { std::memcpy(&b[at], &v, 4); };
  const auto get32 = [](const std::string& b, std::size_t at) {
    std::uint32_t v;
    std::memcpy(&v, &b[at], 4);
    return v;
  };
  EXPECT_REFUSED(ParseError, put(good.substr(0, good.size() - 8)), "GLB header says");
  std::string b = good;
  const std::size_t bin_at = 20 + get32(good, 12);
  le32(b, bin_at, get32(good, bin_at) + 8);  // BIN claims 8 bytes more than the file holds
  EXPECT_REFUSED(ParseError, put(b), "GLB chunk 1 claims");
  b = good;
  le32(b, 4, 1);
  EXPECT_REFUSED(ParseError, put(b), "GLB version 1");
  // The JSON claiming a 2 GiB buffer in a 3 kB file: refused, nothing allocated for it.
  json j = json::parse(good.substr(20, get32(good, 12)));
  j["buffers"][0]["byteLength"] = std::uint64_t{2147483648};
  std::string js = j.dump();
  js.append((4 - js.size() % 4) % 4, ' ');
  std::string glb = good.substr(0, 12);
  glb += std::string(8, '\0') + js + good.substr(bin_at);
  le32(glb, 12, static_cast<std::uint32_t>(js.size()));
  le32(glb, 16, 0x4E4F534A);
  le32(glb, 8, static_cast<std::uint32_t>(glb.size()));
  EXPECT_REFUSED(ParseError, put(glb), "byteLength");
  EXPECT_REFUSED(ParseError, put("glTF\x02\0\0\0"), "20-byte header");
  EXPECT_REFUSED(ParseError, put("{\"asset\": "), "not a readable glTF");
}

// Random byte damage to the .glb and the .gltf: read or refused with a skyshade::Error, never
// a crash, hang or another exception (run under ASan in CI). Deterministic (fixed seed).
TEST(GltfHostile, RandomCorruptionNeverCrashes) {
  Scratch s;
  for (const std::string name : {"house.glb", "house.gltf"}) {
    const std::string good = slurp(kDir + "/" + name);
    std::uint64_t state = 0x9E3779B97F4A7C15ull;
    const auto next = [&] {
      state ^= state << 13, state ^= state >> 7, state ^= state << 17;  // xorshift64
      return state;
    };
    std::size_t read = 0, refused = 0;
    for (int trial = 0; trial < 300; ++trial) {
      std::string bad = good;
      const int flips = 1 + static_cast<int>(next() % 4);
      for (int f = 0; f < flips; ++f) bad[next() % bad.size()] = static_cast<char>(next() & 0xFF);
      if (next() % 8 == 0) bad.resize(next() % bad.size());  // truncated too, sometimes
      const std::string path = (s.dir / name).string();
      spit(path, bad);
      spit((s.dir / "house.bin").string(), s.bin);
      try {
        read_gltf(path);
        ++read;
      } catch (const Error&) {
        ++refused;
      } catch (const std::exception& e) {
        ADD_FAILURE() << name << " trial " << trial << ": not a skyshade::Error: " << e.what();
      }
    }
    EXPECT_GT(refused, 30u) << name;
    SCOPED_TRACE(name + ": " + std::to_string(read) + " read, " + std::to_string(refused) + " refused");
  }
}

// ---- the render: the roof's and the walls' pixels show their own colours.

calib::CameraModel camera() {
  return calib::CameraModel::from_parameters("LENSMODEL_OPENCV8", {400, 400, 319.5, 239.5, -0.05, 0, 0, 0, 0, 0, 0, 0}, 640, 480);
}

Eigen::Matrix4d look_at(const Eigen::Vector3d& eye, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - eye).normalized(), x = z.cross(Eigen::Vector3d::UnitZ()).normalized(), y = z.cross(x);
  Eigen::Matrix3d R;
  R.row(0) = x, R.row(1) = y, R.row(2) = z;
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  T.topLeftCorner<3, 3>() = R;
  T.topRightCorner<3, 1>() = -R * eye;
  return T;
}

// Rendered twice under the same light: with the file's albedo, and grey (0.6) everywhere. Where
// a triangle of albedo a is seen, the first image is the second x a / 0.6 in every channel.
TEST(GltfRender, RoofAndWallPixelsShowTheirMaterials) {
  const IgnoreLlvmpipeLeaks ignore;
  const Scene scene = read_scene(kDir + "/scene.json");
  const Mesh enu = scene.model_enu();
  SkyLighting light;
  light.sh9_sky[0] = Eigen::Vector3d::Constant(4000);
  light.sun_visible = true;
  light.sun_dir_enu = Eigen::Vector3d(0.3, -0.5, 0.8).normalized();
  light.sun_rgb_lux = Eigen::Vector3d::Constant(60000);
  const RayCaster caster(enu);
  const Shader shader(light);
  const ShadedMesh shaded = shade_mesh(enu, shader, &caster);
  const double white = shader.irradiance({0, 0, 1}).maxCoeff();
  Mesh grey = enu;
  grey.albedo_rgb.clear();
  std::optional<Compositor> comp;
  try {
    comp.emplace(camera());
  } catch (const IoError& e) {
    GTEST_SKIP() << "EGL/OpenGL unavailable: " << e.what();
  }
  comp->set_model(shaded.positions);
  comp->set_planes({});
  RgbImage bg;
  bg.width = 640, bg.height = 480;
  bg.rgb.assign(640 * 480 * 3, 30);
  const Eigen::Matrix4d T = look_at({9, -3, 8}, {0, 10, 2.5});
  comp->set_model_colours(display_colours(shaded, enu, 0.6, white));
  const RgbImage colour = comp->render(T, bg);
  comp->set_model_colours(display_colours(shaded, grey, 0.6, white));
  const RgbImage plain = comp->render(T, bg);
  const auto matches = [&](std::size_t p, const Eigen::Vector3f& a) {
    for (int c = 0; c < 3; ++c) {
      const double g = plain.rgb[3 * p + static_cast<std::size_t>(c)] / 255.0;
      const double want = 255 * linear_to_srgb(std::min(1.0, srgb_to_linear(g) * static_cast<double>(a[c]) / 0.6));
      if (std::abs(want - colour.rgb[3 * p + static_cast<std::size_t>(c)]) > 2.5 || want > 250) return false;
    }
    return true;
  };
  std::size_t roof = 0, walls = 0, model = 0;
  for (std::size_t p = 0; p < 640 * 480; ++p) {
    if (plain.rgb[3 * p] == 30 && plain.rgb[3 * p + 1] == 30 && plain.rgb[3 * p + 2] == 30) continue;  // background
    ++model;
    roof += matches(p, kRoof);
    walls += matches(p, kPlaster);
  }
  // The house covers ~15 % of the view; roof and walls each a good share of it.
  EXPECT_GT(model, 20000u);
  EXPECT_GT(roof, model / 5) << roof << " of " << model;
  EXPECT_GT(walls, model / 10) << walls << " of " << model;
  EXPECT_GT(roof + walls, model * 6 / 10) << roof << " + " << walls << " of " << model;
}

}  // namespace
}  // namespace skyshade::runtime
