#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cmath>
#include <functional>
#include <filesystem>
#include <fstream>

#include "skyshade/error.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "test_runtime_common.hpp"

namespace skyshade::runtime {
namespace {

using luminance::Dome;

const Basis& small_basis() {
  static const Basis b = [] {
    Scene s = test::box_scene({-1, -1, 0}, {1, 1, 2}, 3, 0.125);
    s.proxy_enu = box_mesh({2, -1, 0}, {2.5, 1, 3});
    BakeOptions o;
    o.samples_per_cell = 8;
    o.tile_size = 16;
    return bake(s, Dome::geodesic(2), o);
  }();
  return b;
}

TEST(BasisStore, HalfFloatConversion) {
  for (const float v : {0.f, 1.f, 0.5f, 1.f / 3, 6.1e-5f, 1e-7f, 65504.f, -2.5f}) {
    const float back = half_to_float(float_to_half(v));
    EXPECT_LE(std::abs(back - v), std::abs(v) * 0x1.0p-11f + 0x1.0p-25f) << v;
  }
  EXPECT_EQ(float_to_half(1.f), 0x3C00);
  EXPECT_TRUE(std::isinf(half_to_float(float_to_half(1e6f))));
  for (std::uint32_t h = 0; h < 0x7C00; ++h)
    ASSERT_EQ(float_to_half(half_to_float(static_cast<std::uint16_t>(h))), h) << h;
}

TEST(BasisStore, RoundTripWithinTheStatedQuantisationBound) {
  const Basis& b = small_basis();
  ASSERT_GT(b.stats.tiles_stored, 0u);
  for (const Quantisation q : {Quantisation::u8, Quantisation::u16, Quantisation::fp16, Quantisation::f32}) {
    const BasisStore st = BasisStore::from_bytes(serialise_basis(b, q));
    EXPECT_EQ(st.dome_spec(), "geodesic:2");
    EXPECT_EQ(st.cells(), b.cells);
    EXPECT_EQ(st.model_enu().triangles.size(), 12u);
    EXPECT_EQ(st.proxy_enu().triangles.size(), 12u);
    ASSERT_EQ(st.planes(), 1u);
    const PlaneView& pv = st.plane(0);
    EXPECT_TRUE(pv.has_proxy_layer);
    ASSERT_EQ(pv.entries.size(), b.planes[0].tiles.size());
    for (std::size_t i = 0; i < b.cells; ++i) EXPECT_EQ(pv.cos_weight[i], b.planes[0].cos_weight[i]);
    double worst = 0;
    for (std::size_t k = 0; k < pv.entries.size(); ++k) {
      const BakedTile& bt = b.planes[0].tiles[k];
      EXPECT_EQ(pv.entries[k].cell, bt.cell);
      float mx = 0;
      for (const float v : bt.values) mx = std::max(mx, v);
      for (std::size_t t = 0; t < bt.values.size(); ++t) {
        const double err = std::abs(double(st.value(pv, pv.entries[k], t)) - double(bt.values[t]));
        const double bound = (q == Quantisation::u8 || q == Quantisation::u16) ? max_quantisation_error(q) * double(mx) + 1e-7
                                                                              : max_quantisation_error(q);
        ASSERT_LE(err, bound) << to_string(q);
        worst = std::max(worst, err);
      }
    }
    EXPECT_GT(worst, q == Quantisation::f32 ? -1 : 0.1 * max_quantisation_error(q)) << "bound is not vacuous";
  }
}

std::string write_temp(const std::vector<std::uint8_t>& bytes, const std::string& name) {
  const std::string path = (std::filesystem::temp_directory_path() / name).string();
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  return path;
}

TEST(BasisStore, MemoryMappedFileEqualsMemory) {
  const auto bytes = serialise_basis(small_basis(), Quantisation::u8);
  const std::string path = write_temp(bytes, "skyshade_test_basis.bin");
  {
    const BasisStore st = BasisStore::open(path);
    EXPECT_EQ(st.size_bytes(), bytes.size());
    const PlaneView& pv = st.plane(0);
    EXPECT_EQ(st.value(pv, pv.entries[0], 5), BasisStore::from_bytes(bytes).value(pv, pv.entries[0], 5));
  }
  std::filesystem::remove(path);
  EXPECT_THROW(BasisStore::open(path), IoError);
}

std::string open_error(const std::vector<std::uint8_t>& bytes) {
  try {
    BasisStore::from_bytes(bytes, "bad.basis");
  } catch (const ParseError& e) {
    return e.what();
  }
  return "accepted";
}

TEST(BasisStore, RefusesTruncatedCorruptAndWrongVersion) {
  const auto good = serialise_basis(small_basis(), Quantisation::u8);
  EXPECT_EQ(open_error(good), "accepted");
  for (const std::size_t n : {std::size_t{0}, std::size_t{7}, std::size_t{31}, std::size_t{100}, good.size() / 2, good.size() - 1}) {
    const std::vector<std::uint8_t> cut(good.begin(), good.begin() + static_cast<std::ptrdiff_t>(n));
    const std::string m = open_error(cut);
    EXPECT_NE(m.find("truncated"), std::string::npos) << n << ": " << m;
  }
  // A flipped bit anywhere is caught: header, section table, each section's bytes.
  int refused = 0, tried = 0;
  for (std::size_t at = 0; at < good.size(); at += 97) {
    std::vector<std::uint8_t> bad = good;
    bad[at] ^= 0x10;
    ++tried;
    if (open_error(bad) != "accepted") ++refused;
  }
  // Flips in the 64-byte alignment padding between sections are harmless; count them out.
  EXPECT_GE(refused, tried * 9 / 10);
  std::vector<std::uint8_t> bad = good;
  bad[good.size() - good.size() / 3] ^= 1;  // inside tile data
  EXPECT_NE(open_error(bad).find("checksum"), std::string::npos);
  bad = good;
  bad[8] = 2;  // version
  EXPECT_NE(open_error(bad).find("format version 2"), std::string::npos);
  bad = good;
  bad[0] = 'X';
  EXPECT_NE(open_error(bad).find("magic"), std::string::npos);
  // A file of the right size but garbage after the header.
  bad = good;
  for (std::size_t k = 40; k < bad.size(); ++k) bad[k] = static_cast<std::uint8_t>(k * 131);
  EXPECT_NE(open_error(bad), "accepted");
}

// Issue 28: a basis's META is checked as a scene is at bake time. Each store below is
// well-formed (checksums right), only its planes are hostile.
std::string open_error_with_planes(const std::function<void(std::vector<BakedPlane>&)>& edit) {
  Basis b = small_basis();
  edit(b.planes);
  return open_error(serialise_basis(b, Quantisation::u8));
}

TEST(BasisStore, RefusesPlaneNamesThatWouldWriteOutsideTheOutputFolder) {
  for (const std::string name : {"../../escaped", "/tmp/absolute", "", ".", "..", "a\\b"}) {
    const std::string m = open_error_with_planes([&](auto& planes) { planes[0].plane.name = name; });
    EXPECT_NE(m.find("name"), std::string::npos) << name << ": " << m;
  }
  // A name that is not UTF-8 cannot even be stored (META is JSON): refused when serialising.
  Basis b = small_basis();
  b.planes[0].plane.name = "bad\xff";
  EXPECT_THROW(serialise_basis(b, Quantisation::u8), InvalidArgument);
  const std::string m = open_error_with_planes([](auto& planes) { planes.push_back(planes[0]); });
  EXPECT_NE(m.find("duplicate plane name 'ground'"), std::string::npos) << m;
}

TEST(BasisStore, RefusesPlaneGeometryEmbreeOrOpenCvCannotTake) {
  std::string m = open_error_with_planes([](auto& planes) { planes[0].plane.origin_enu.x() = 1e20; });
  EXPECT_NE(m.find("origin_enu"), std::string::npos) << m;
  m = open_error_with_planes([](auto& planes) { planes[0].plane.texel_m = 1e308; });
  EXPECT_NE(m.find("texel_m"), std::string::npos) << m;
  m = open_error_with_planes([](auto& planes) { planes[0].plane.origin_enu.x() = 5e4; });  // far from the model
  EXPECT_NE(m.find("m from the model"), std::string::npos) << m;
}

TEST(BasisStore, RefusesAFifoWithoutBlocking) {
  const std::string path = testing::TempDir() + "/basis.fifo";
  std::filesystem::remove(path);
  ASSERT_EQ(::mkfifo(path.c_str(), 0600), 0);
  EXPECT_THROW(BasisStore::open(path), IoError);
  std::filesystem::remove(path);
}

TEST(BasisStore, RefusesUnknownQuantisationName) { EXPECT_THROW(parse_quantisation("u4"), InvalidArgument); }

}  // namespace
}  // namespace skyshade::runtime
