#include "skyshade/base/write_file.hpp"
#include "skyshade/runtime/basis_store.hpp"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <tuple>

#include <nlohmann/json.hpp>

#include "skyshade/error.hpp"
#include "skyshade/base/read_file.hpp"
#include "skyshade/base/unique_fd.hpp"
#include "skyshade/runtime/scene.hpp"

namespace skyshade::runtime {

static_assert(std::endian::native == std::endian::little, "the basis store is little-endian");

Quantisation parse_quantisation(const std::string& name) {
  if (name == "u8") return Quantisation::u8;
  if (name == "u16") return Quantisation::u16;
  if (name == "fp16") return Quantisation::fp16;
  if (name == "f32") return Quantisation::f32;
  throw InvalidArgument("unknown quantisation '" + name + "' (u8, u16, fp16, f32)");
}
std::string to_string(Quantisation q) {
  switch (q) {
    case Quantisation::u8: return "u8";
    case Quantisation::u16: return "u16";
    case Quantisation::fp16: return "fp16";
    case Quantisation::f32: return "f32";
  }
  return "?";
}
std::size_t bytes_per_value(Quantisation q) {
  switch (q) {
    case Quantisation::u8: return 1;
    case Quantisation::u16:
    case Quantisation::fp16: return 2;
    case Quantisation::f32: return 4;
  }
  return 0;
}
double max_quantisation_error(Quantisation q) {
  switch (q) {
    case Quantisation::u8: return 1.0 / 510;
    case Quantisation::u16: return 1.0 / 131070;
    case Quantisation::fp16: return std::ldexp(1.0, -12);
    case Quantisation::f32: return std::ldexp(1.0, -25);
  }
  return 0;
}

std::uint16_t float_to_half(float f) {
  const std::uint32_t x = std::bit_cast<std::uint32_t>(f);
  const std::uint32_t sign = (x >> 16) & 0x8000u;
  const std::uint32_t ax = x & 0x7FFFFFFFu;
  if (ax >= 0x7F800000u) return static_cast<std::uint16_t>(sign | 0x7C00u | (ax > 0x7F800000u ? 0x200u : 0));
  if (ax >= 0x477FF000u) return static_cast<std::uint16_t>(sign | 0x7C00u);  // rounds to inf
  if (ax < 0x38800000u) {  // subnormal half (or zero): scale into place with rounding
    const float a = std::bit_cast<float>(ax);
    const auto m = static_cast<std::uint32_t>(std::nearbyint(a * 16777216.0f));  // 2^24
    return static_cast<std::uint16_t>(sign | m);
  }
  const std::uint32_t e = ((ax >> 23) - 112) << 10, m = (ax >> 13) & 0x3FFu;
  std::uint32_t h = e | m;
  const std::uint32_t rest = ax & 0x1FFFu;
  if (rest > 0x1000u || (rest == 0x1000u && (h & 1u))) ++h;  // round to nearest even
  return static_cast<std::uint16_t>(sign | h);
}

float half_to_float(std::uint16_t h) {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  const std::uint32_t e = (h >> 10) & 0x1Fu, m = h & 0x3FFu;
  if (e == 0) {
    const float v = static_cast<float>(m) * 5.9604644775390625e-8f;  // 2^-24
    return sign ? -v : v;
  }
  if (e == 31) return std::bit_cast<float>(sign | 0x7F800000u | (m << 13));
  return std::bit_cast<float>(sign | ((e + 112) << 23) | (m << 13));
}

namespace {

using nlohmann::json;

constexpr char kMagic[8] = {'S', 'K', 'Y', 'S', 'H', 'B', 'A', 'S'};
constexpr std::size_t kHeaderBytes = 32, kSectionBytes = 32, kAlign = 64;

std::uint64_t fnv1a64(const std::uint8_t* p, std::size_t n) {
  std::uint64_t h = 0xCBF29CE484222325ull;
  for (std::size_t k = 0; k < n; ++k) h = (h ^ p[k]) * 0x100000001B3ull;
  return h;
}

struct Section {
  char tag[4];
  std::uint32_t index;
  std::uint64_t offset, size, checksum;
};
static_assert(sizeof(Section) == kSectionBytes);

template <typename T>
void put(std::vector<std::uint8_t>& b, const T& v) {
  const auto* p = reinterpret_cast<const std::uint8_t*>(&v);
  b.insert(b.end(), p, p + sizeof(T));
}
void pad(std::vector<std::uint8_t>& b) {
  while (b.size() % kAlign) b.push_back(0);
}

json vec_json(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

void put_mesh(std::vector<std::uint8_t>& b, const Mesh& m) {
  put(b, static_cast<std::uint64_t>(m.vertices.size()));
  put(b, static_cast<std::uint64_t>(m.triangles.size()));
  for (const auto& v : m.vertices) put(b, v.x()), put(b, v.y()), put(b, v.z());
  for (const auto& t : m.triangles) put(b, t[0]), put(b, t[1]), put(b, t[2]);
}

}  // namespace

std::vector<std::uint8_t> serialise_basis(const Basis& basis, Quantisation q) {
  const std::size_t T2 = static_cast<std::size_t>(basis.tile_size) * static_cast<std::size_t>(basis.tile_size);
  const std::size_t bpv = bytes_per_value(q);
  struct Blob {
    char tag[4];
    std::uint32_t index;
    std::vector<std::uint8_t> bytes;
  };
  std::vector<Blob> blobs;
  json meta;
  meta["format"] = "skyshade-basis";
  meta["format_version"] = kBasisFormatVersion;
  meta["dome"] = basis.dome_spec;
  meta["cells"] = basis.cells;
  meta["tile_size"] = basis.tile_size;
  meta["samples_per_cell"] = basis.samples_per_cell;
  meta["seed"] = basis.seed;
  meta["quantisation"] = to_string(q);
  meta["max_error"] = max_quantisation_error(q);
  meta["bake"] = {{"seconds", basis.stats.seconds},
                  {"rays", basis.stats.rays},
                  {"rays_per_s", basis.stats.rays_per_s},
                  {"threads", basis.stats.threads},
                  {"pairs", basis.stats.pairs},
                  {"pairs_below_horizon", basis.stats.pairs_below_horizon},
                  {"pairs_culled", basis.stats.pairs_culled},
                  {"pairs_traced_empty", basis.stats.pairs_traced_empty},
                  {"tiles_stored", basis.stats.tiles_stored}};
  json planes = json::array();
  for (std::size_t j = 0; j < basis.planes.size(); ++j) {
    const BakedPlane& bp = basis.planes[j];
    if (bp.cos_weight.size() != basis.cells) throw InvalidArgument("plane '" + bp.plane.name + "': cos_weight size != cells");
    planes.push_back({{"name", bp.plane.name},
                      {"origin_enu", vec_json(bp.plane.origin_enu)},
                      {"u_axis", vec_json(bp.plane.u_axis)},
                      {"v_axis", vec_json(bp.plane.v_axis)},
                      {"size_m", {bp.plane.size_m.x(), bp.plane.size_m.y()}},
                      {"texel_m", bp.plane.texel_m},
                      {"tiles_x", bp.tiles_x},
                      {"tiles_y", bp.tiles_y},
                      {"entries", bp.tiles.size()}});
    Blob cw{{'C', 'W', 'G', 'T'}, static_cast<std::uint32_t>(j), {}};
    for (const double c : bp.cos_weight) put(cw.bytes, c);
    Blob dir{{'T', 'D', 'I', 'R'}, static_cast<std::uint32_t>(j), {}};
    Blob dat{{'T', 'D', 'A', 'T'}, static_cast<std::uint32_t>(j), {}};
    for (const BakedTile& bt : bp.tiles) {
      if (bt.values.size() != T2) throw InvalidArgument("baked tile of the wrong size");
      float mx = 0;
      for (const float v : bt.values) {
        if (!(v >= 0 && v <= 1)) throw InvalidArgument("baked value outside [0, 1]: " + format_value(static_cast<double>(v)));
        mx = std::max(mx, v);
      }
      TileEntry e{bt.cell, bt.tile, bt.layer, {0, 0, 0}, 1.f, dat.bytes.size()};
      switch (q) {
        case Quantisation::u8:
        case Quantisation::u16: {
          const float qmax = q == Quantisation::u8 ? 255.f : 65535.f;
          e.scale = mx > 0 ? mx / qmax : 0.f;
          for (const float v : bt.values) {
            const float x = e.scale > 0 ? std::min(qmax, std::nearbyint(v / e.scale)) : 0.f;
            if (q == Quantisation::u8)
              put(dat.bytes, static_cast<std::uint8_t>(x));
            else
              put(dat.bytes, static_cast<std::uint16_t>(x));
          }
          break;
        }
        case Quantisation::fp16:
          for (const float v : bt.values) put(dat.bytes, float_to_half(v));
          break;
        case Quantisation::f32:
          for (const float v : bt.values) put(dat.bytes, v);
          break;
      }
      (void)bpv;
      pad(dat.bytes);
      put(dir.bytes, e);
    }
    blobs.push_back(std::move(cw));
    blobs.push_back(std::move(dir));
    blobs.push_back(std::move(dat));
  }
  meta["planes"] = planes;
  Blob geom{{'G', 'E', 'O', 'M'}, 0, {}};
  put_mesh(geom.bytes, basis.model_enu);
  put_mesh(geom.bytes, basis.proxy_enu);
  std::string mj;
  try {
    mj = meta.dump();
  } catch (const json::type_error& e) {  // a plane name that is not UTF-8 cannot go into META
    throw InvalidArgument(std::string("basis META cannot be written: ") + e.what());
  }
  Blob mb{{'M', 'E', 'T', 'A'}, 0, std::vector<std::uint8_t>(mj.begin(), mj.end())};
  blobs.insert(blobs.begin(), std::move(geom));
  blobs.insert(blobs.begin(), std::move(mb));

  std::vector<std::uint8_t> out(kHeaderBytes + kSectionBytes * blobs.size(), 0);
  pad(out);
  std::vector<Section> table;
  for (const Blob& b : blobs) {
    Section s{};
    std::memcpy(s.tag, b.tag, 4);
    s.index = b.index;
    s.offset = out.size();
    s.size = b.bytes.size();
    s.checksum = fnv1a64(b.bytes.data(), b.bytes.size());
    out.insert(out.end(), b.bytes.begin(), b.bytes.end());
    pad(out);
    table.push_back(s);
  }
  std::memcpy(out.data(), kMagic, 8);
  const std::uint32_t version = kBasisFormatVersion, count = static_cast<std::uint32_t>(table.size());
  const std::uint64_t file_size = out.size();
  std::memcpy(out.data() + 8, &version, 4);
  std::memcpy(out.data() + 12, &count, 4);
  std::memcpy(out.data() + 16, &file_size, 8);
  std::memcpy(out.data() + kHeaderBytes, table.data(), table.size() * kSectionBytes);
  const std::uint64_t table_sum = fnv1a64(out.data() + kHeaderBytes, table.size() * kSectionBytes);
  std::memcpy(out.data() + 24, &table_sum, 8);
  return out;
}

void write_basis(const std::string& path, const Basis& basis, Quantisation q) {
  const std::vector<std::uint8_t> bytes = serialise_basis(basis, q);
  write_file_replacing(path, std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()), "basis store");
}

// ---- Reading -------------------------------------------------------------------------------

namespace {
// The one owner of a read-only mapping.
class MappedFile {
 public:
  explicit MappedFile(const std::string& path) {
    // O_NONBLOCK: a FIFO must not block open(); fstat() then refuses anything not regular.
    const UniqueFd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK));  // closed on return: the mapping keeps the file
    if (!fd) throw IoError("cannot open basis store '" + path + "': " + std::strerror(errno));
    struct stat st {};
    if (::fstat(fd.get(), &st) != 0) throw IoError("cannot stat '" + path + "'");
    if (!S_ISREG(st.st_mode))
      throw IoError("basis store '" + path + "' is " + file_type_name(st.st_mode) + ", not a regular file");
    size_ = static_cast<std::size_t>(st.st_size);
    if (size_ > 0) {
      void* p = ::mmap(nullptr, size_, PROT_READ, MAP_PRIVATE, fd.get(), 0);
      if (p == MAP_FAILED) throw IoError("cannot map '" + path + "': " + std::strerror(errno));
      data_ = static_cast<const std::uint8_t*>(p);
    }
  }
  ~MappedFile() {
    if (data_) ::munmap(const_cast<std::uint8_t*>(data_), size_);
  }
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;
  const std::uint8_t* data() const { return data_; }
  std::size_t size() const { return size_; }

 private:
  const std::uint8_t* data_ = nullptr;
  std::size_t size_ = 0;
};

Mesh read_mesh(const std::uint8_t*& p, const std::uint8_t* end, const std::string& at) {
  const auto need = [&](std::size_t n) {
    if (static_cast<std::size_t>(end - p) < n) throw ParseError(at + "GEOM section truncated");
  };
  std::uint64_t nv = 0, nt = 0;
  need(16);
  std::memcpy(&nv, p, 8);
  std::memcpy(&nt, p + 8, 8);
  p += 16;
  if (nv > (1ull << 32) || nt > (1ull << 32)) throw ParseError(at + "GEOM counts out of range");
  Mesh m;
  need(nv * 12 + nt * 12);
  m.vertices.resize(nv);
  for (auto& v : m.vertices) {
    std::memcpy(v.data(), p, 12);
    p += 12;
    if (!v.allFinite()) throw ParseError(at + "GEOM holds a non-finite vertex");
  }
  m.triangles.resize(nt);
  for (auto& t : m.triangles) {
    std::memcpy(t.data(), p, 12);
    p += 12;
    for (const auto i : t)
      if (i >= nv) throw ParseError(at + "GEOM triangle index out of range");
  }
  return m;
}
}  // namespace

struct BasisStore::Impl {
  std::unique_ptr<MappedFile> file;
  std::vector<std::uint8_t> owned;
  const std::uint8_t* base = nullptr;
  std::size_t size = 0;
  std::string name, meta_text, dome;
  std::size_t cells = 0;
  int tile_size = 0, samples = 0;
  Quantisation q = Quantisation::u8;
  std::vector<PlaneView> planes;
  Mesh model, proxy;

  void parse() {
    const std::string at = "basis store '" + name + "': ";
    if (size < kHeaderBytes) throw ParseError(at + "truncated (" + std::to_string(size) + " bytes, no header)");
    if (std::memcmp(base, kMagic, 8) != 0) throw ParseError(at + "not a skyshade basis store (bad magic)");
    std::uint32_t version = 0, count = 0;
    std::uint64_t file_size = 0, table_sum = 0;
    std::memcpy(&version, base + 8, 4);
    std::memcpy(&count, base + 12, 4);
    std::memcpy(&file_size, base + 16, 8);
    std::memcpy(&table_sum, base + 24, 8);
    if (version != kBasisFormatVersion)
      throw ParseError(at + "format version " + std::to_string(version) + ", this build reads " +
                       std::to_string(kBasisFormatVersion) + " (re-bake)");
    if (file_size != size)
      throw ParseError(at + "truncated or padded: header says " + std::to_string(file_size) + " bytes, file has " +
                       std::to_string(size));
    if (count > 3 * 65536 + 2 || kHeaderBytes + std::size_t{count} * kSectionBytes > size)
      throw ParseError(at + "section table out of bounds");
    if (fnv1a64(base + kHeaderBytes, std::size_t{count} * kSectionBytes) != table_sum)
      throw ParseError(at + "section table checksum mismatch (corrupt)");
    std::vector<Section> table(count);
    // An empty table: no memcpy from/to a null data() (undefined even for 0 bytes; fuzz_basis).
    if (count > 0) std::memcpy(table.data(), base + kHeaderBytes, std::size_t{count} * kSectionBytes);
    const auto find = [&](const char* tag, std::uint32_t index) -> std::pair<const std::uint8_t*, std::size_t> {
      for (const Section& s : table)
        if (std::memcmp(s.tag, tag, 4) == 0 && s.index == index) return {base + s.offset, s.size};
      throw ParseError(at + "missing section " + std::string(tag, 4) + " " + std::to_string(index));
    };
    for (const Section& s : table) {
      const std::string tag(s.tag, 4);
      if (s.offset % kAlign != 0 || s.offset > size || s.size > size - s.offset)
        throw ParseError(at + "section " + tag + " " + std::to_string(s.index) + " out of bounds");
      if (fnv1a64(base + s.offset, s.size) != s.checksum)
        throw ParseError(at + "section " + tag + " " + std::to_string(s.index) + " checksum mismatch (corrupt)");
    }
    const auto [mp, ms] = find("META", 0);
    meta_text.assign(reinterpret_cast<const char*>(mp), ms);
    json meta;
    try {
      meta = json::parse(meta_text);
      if (meta.at("format").get<std::string>() != "skyshade-basis") throw ParseError(at + "META format is not skyshade-basis");
      dome = meta.at("dome").get<std::string>();
      cells = meta.at("cells").get<std::size_t>();
      tile_size = meta.at("tile_size").get<int>();
      samples = meta.at("samples_per_cell").get<int>();
      q = parse_quantisation(meta.at("quantisation").get<std::string>());
      // The recombiner reads tiles in strips of 16 values: a tile side must be a multiple of 4.
      if (tile_size < 4 || tile_size > 1024 || tile_size % 4 != 0 || cells == 0 || cells > 1u << 20)
        throw ParseError(at + "META tile_size " + std::to_string(tile_size) + " or cells " + std::to_string(cells) +
                         " out of range (tile_size a multiple of 4 in [4, 1024], cells in [1, 2^20])");
      const auto& pj = meta.at("planes");
      for (std::size_t j = 0; j < pj.size(); ++j) {
        const json& p = pj[j];
        PlaneView v;
        v.plane.name = p.at("name").get<std::string>();
        for (int k = 0; k < 3; ++k) {
          v.plane.origin_enu[k] = p.at("origin_enu").at(static_cast<std::size_t>(k)).get<double>();
          v.plane.u_axis[k] = p.at("u_axis").at(static_cast<std::size_t>(k)).get<double>();
          v.plane.v_axis[k] = p.at("v_axis").at(static_cast<std::size_t>(k)).get<double>();
        }
        v.plane.size_m = {p.at("size_m").at(0).get<double>(), p.at("size_m").at(1).get<double>()};
        v.plane.texel_m = p.at("texel_m").get<double>();
        try {
          // As at bake time: relight writes DIR/<name>.exr, and Embree aborts on wild geometry.
          validate_plane_name(v.plane.name);
          v.plane.validate();
        } catch (const InvalidArgument& e) {
          throw ParseError(at + e.what());
        }
        v.tiles_x = p.at("tiles_x").get<int>();
        v.tiles_y = p.at("tiles_y").get<int>();
        if (v.tiles_x != (v.plane.columns() + tile_size - 1) / tile_size ||
            v.tiles_y != (v.plane.rows() + tile_size - 1) / tile_size)
          throw ParseError(at + "plane '" + v.plane.name + "' tile counts disagree with its size");
        const auto idx = static_cast<std::uint32_t>(j);
        const auto [cp, cs] = find("CWGT", idx);
        if (cs != cells * sizeof(double)) throw ParseError(at + "CWGT " + std::to_string(j) + " has the wrong size");
        v.cos_weight = {reinterpret_cast<const double*>(cp), cells};
        for (const double c : v.cos_weight)
          if (!(c >= 0 && c <= 1)) throw ParseError(at + "CWGT value outside [0, 1]");
        const auto [dp, ds] = find("TDIR", idx);
        if (ds % sizeof(TileEntry) != 0 || ds / sizeof(TileEntry) != p.at("entries").get<std::size_t>())
          throw ParseError(at + "TDIR " + std::to_string(j) + " has the wrong size");
        v.entries = {reinterpret_cast<const TileEntry*>(dp), ds / sizeof(TileEntry)};
        const auto [tp, ts] = find("TDAT", idx);
        v.data = tp;
        const std::size_t tile_bytes = std::size_t(tile_size) * std::size_t(tile_size) * bytes_per_value(q);
        const std::size_t ntiles = std::size_t(v.tiles_x) * std::size_t(v.tiles_y);
        v.tile_begin.assign(ntiles + 1, 0);
        for (std::size_t k = 0; k < v.entries.size(); ++k) {
          const TileEntry& e = v.entries[k];
          if (e.cell >= cells || e.tile >= ntiles || e.layer > 1 || !(std::isfinite(e.scale) && e.scale >= 0) ||
              e.offset > ts || tile_bytes > ts - e.offset || e.offset % 64 != 0)
            throw ParseError(at + "TDIR " + std::to_string(j) + " entry " + std::to_string(k) + " is invalid");
          if (k > 0) {
            const TileEntry& f = v.entries[k - 1];
            if (std::tie(f.tile, f.layer, f.cell) >= std::tie(e.tile, e.layer, e.cell))
              throw ParseError(at + "TDIR " + std::to_string(j) + " is not sorted");
          }
          if (e.layer == 1) v.has_proxy_layer = true;
          ++v.tile_begin[e.tile + 1];
        }
        for (std::size_t t = 0; t < ntiles; ++t) v.tile_begin[t + 1] += v.tile_begin[t];
        planes.push_back(std::move(v));
      }
    } catch (const json::exception& e) {
      throw ParseError(at + "META: " + e.what());
    } catch (const InvalidArgument& e) {
      throw ParseError(at + "META: " + e.what());
    }
    const auto [gp, gs] = find("GEOM", 0);
    const std::uint8_t* p = gp;
    model = read_mesh(p, gp + gs, at);
    proxy = read_mesh(p, gp + gs, at);
    std::vector<ShadowPlane> shadow_planes;
    for (const PlaneView& v : planes) shadow_planes.push_back(v.plane);
    try {
      validate_planes(shadow_planes, bounding_box(model));  // unique names, near the model
    } catch (const InvalidArgument& e) {
      throw ParseError(at + "META: " + e.what());
    }
  }
};

BasisStore::BasisStore(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
BasisStore::BasisStore(BasisStore&&) noexcept = default;
BasisStore& BasisStore::operator=(BasisStore&&) noexcept = default;
BasisStore::~BasisStore() = default;

BasisStore BasisStore::open(const std::string& path) {
  auto impl = std::make_unique<Impl>();
  impl->file = std::make_unique<MappedFile>(path);
  impl->base = impl->file->data();
  impl->size = impl->file->size();
  impl->name = path;
  impl->parse();
  return BasisStore(std::move(impl));
}

BasisStore BasisStore::from_bytes(std::vector<std::uint8_t> bytes, const std::string& name) {
  auto impl = std::make_unique<Impl>();
  impl->owned = std::move(bytes);
  impl->base = impl->owned.data();
  impl->size = impl->owned.size();
  impl->name = name;
  impl->parse();
  return BasisStore(std::move(impl));
}

const std::string& BasisStore::dome_spec() const { return impl_->dome; }
std::size_t BasisStore::cells() const { return impl_->cells; }
int BasisStore::tile_size() const { return impl_->tile_size; }
int BasisStore::samples_per_cell() const { return impl_->samples; }
Quantisation BasisStore::quantisation() const { return impl_->q; }
std::size_t BasisStore::planes() const { return impl_->planes.size(); }
const PlaneView& BasisStore::plane(std::size_t j) const { return impl_->planes.at(j); }
const Mesh& BasisStore::model_enu() const { return impl_->model; }
const Mesh& BasisStore::proxy_enu() const { return impl_->proxy; }
std::size_t BasisStore::size_bytes() const { return impl_->size; }
const std::string& BasisStore::meta_json() const { return impl_->meta_text; }

float BasisStore::value(const PlaneView& p, const TileEntry& e, std::size_t t) const {
  const std::uint8_t* d = p.data + e.offset;
  switch (impl_->q) {
    case Quantisation::u8: return static_cast<float>(d[t]) * e.scale;
    case Quantisation::u16: {
      std::uint16_t v;
      std::memcpy(&v, d + 2 * t, 2);
      return static_cast<float>(v) * e.scale;
    }
    case Quantisation::fp16: {
      std::uint16_t v;
      std::memcpy(&v, d + 2 * t, 2);
      return half_to_float(v) * e.scale;
    }
    case Quantisation::f32: {
      float v;
      std::memcpy(&v, d + 4 * t, 4);
      return v * e.scale;
    }
  }
  return 0;
}

}  // namespace skyshade::runtime
