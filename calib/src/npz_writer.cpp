#include "npz_writer.hpp"

#include <algorithm>
#include <cstring>
#include <limits>

#include <zlib.h>

#include "skyshade/error.hpp"

namespace skyshade::calib::detail {
namespace {

static_assert(sizeof(double) == 8 && std::numeric_limits<double>::is_iec559, "npy '<f8' needs IEEE doubles");

void put_le(std::string& out, std::uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

std::string shape_text(const std::vector<std::size_t>& shape) {
  // Python's tuple repr: (), (n,), (a, b).
  std::string s = "(";
  for (std::size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  if (shape.size() == 1) s += ",";
  return s + ")";
}

std::size_t count(const std::vector<std::size_t>& shape) {
  std::size_t n = 1;
  for (std::size_t d : shape) n *= d;
  return n;
}

void check_count(std::size_t values, const std::vector<std::size_t>& shape) {
  if (values != count(shape))
    throw InvalidArgument("npy: " + std::to_string(values) + " values for shape " + shape_text(shape));
}

// UTF-8 to code points; a byte that does not start a valid sequence becomes U+FFFD.
std::vector<char32_t> code_points(const std::string& s) {
  std::vector<char32_t> out;
  const auto* b = reinterpret_cast<const unsigned char*>(s.data());
  const std::size_t n = s.size();
  for (std::size_t i = 0; i < n;) {
    const unsigned char c = b[i];
    int len = c < 0x80 ? 1 : (c >> 5) == 0x6 ? 2 : (c >> 4) == 0xe ? 3 : (c >> 3) == 0x1e ? 4 : 0;
    char32_t cp = len == 1 ? c : len == 2 ? (c & 0x1f) : len == 3 ? (c & 0x0f) : (c & 0x07);
    bool ok = len > 0 && i + static_cast<std::size_t>(len) <= n;
    for (int k = 1; ok && k < len; ++k) {
      ok = (b[i + static_cast<std::size_t>(k)] & 0xc0) == 0x80;
      cp = (cp << 6) | (b[i + static_cast<std::size_t>(k)] & 0x3f);
    }
    static constexpr char32_t kMin[] = {0, 0, 0x80, 0x800, 0x10000};
    ok = ok && cp >= kMin[len] && cp <= 0x10ffff && !(cp >= 0xd800 && cp <= 0xdfff);
    out.push_back(ok ? cp : U'\ufffd');
    i += ok ? static_cast<std::size_t>(len) : 1;
  }
  return out;
}

// RAII over a raw-deflate zlib stream.
class Deflater {
 public:
  Deflater() {
    if (deflateInit2(&z_, 6, Z_DEFLATED, -15, 8, Z_DEFAULT_STRATEGY) != Z_OK)
      throw IoError("zlib: deflateInit2 failed");
  }
  ~Deflater() { deflateEnd(&z_); }
  Deflater(const Deflater&) = delete;
  Deflater& operator=(const Deflater&) = delete;

  std::string deflate(const std::string& in) {
    std::string out(deflateBound(&z_, static_cast<uLong>(in.size())), '\0');
    z_.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
    z_.avail_in = static_cast<uInt>(in.size());
    z_.next_out = reinterpret_cast<Bytef*>(out.data());
    z_.avail_out = static_cast<uInt>(out.size());
    if (::deflate(&z_, Z_FINISH) != Z_STREAM_END) throw IoError("zlib: deflate did not finish");
    out.resize(z_.total_out);
    return out;
  }

 private:
  z_stream z_{};
};

}  // namespace

NpyArray NpyArray::f8(std::vector<double> values, std::vector<std::size_t> shape) {
  check_count(values.size(), shape);
  NpyArray a;
  a.descr_ = "<f8";
  a.shape_ = std::move(shape);
  for (double v : values) {
    std::uint64_t u = 0;
    std::memcpy(&u, &v, 8);
    put_le(a.data_, u, 8);
  }
  return a;
}

NpyArray NpyArray::i4(std::vector<std::int32_t> values, std::vector<std::size_t> shape) {
  check_count(values.size(), shape);
  NpyArray a;
  a.descr_ = "<i4";
  a.shape_ = std::move(shape);
  for (std::int32_t v : values) put_le(a.data_, static_cast<std::uint32_t>(v), 4);
  return a;
}

NpyArray NpyArray::scalar(double v) { return f8({v}, {}); }

NpyArray NpyArray::scalar(bool v) {
  NpyArray a;
  a.descr_ = "|b1";
  a.data_.push_back(v ? '\1' : '\0');
  return a;
}

NpyArray NpyArray::unicode(const std::vector<std::string>& values, std::vector<std::size_t> shape) {
  check_count(values.size(), shape);
  std::vector<std::vector<char32_t>> cps;
  std::size_t width = 1;  // numpy's '' is '<U1'
  for (const auto& s : values) {
    cps.push_back(code_points(s));
    width = std::max(width, cps.back().size());
  }
  NpyArray a;
  a.descr_ = "<U" + std::to_string(width);
  a.shape_ = std::move(shape);
  for (const auto& c : cps)
    for (std::size_t k = 0; k < width; ++k) put_le(a.data_, k < c.size() ? c[k] : 0, 4);
  return a;
}

NpyArray NpyArray::scalar(const std::string& v) { return unicode({v}, {}); }

std::string NpyArray::npy() const {
  std::string header = "{'descr': '" + descr_ + "', 'fortran_order': False, 'shape': " + shape_text(shape_) + ", }";
  // magic (6) + version (2) + length (2) + header + '\n': a multiple of 64, as numpy pads it.
  const std::size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header += '\n';
  std::string out("\x93NUMPY\x01\x00", 8);
  put_le(out, header.size(), 2);
  return out + header + data_;
}

std::string npz(const std::vector<NpzEntry>& entries) {
  constexpr std::uint64_t kMax32 = 0xffffffffu;
  if (entries.size() > 0xfffe) throw InvalidArgument("npz: too many members (" + std::to_string(entries.size()) + ")");
  std::string zip, central;
  for (const auto& e : entries) {
    const std::string name = e.name + ".npy";
    const std::string raw = e.array.npy();
    Deflater d;
    const std::string packed = d.deflate(raw);
    const std::uint32_t crc =
        static_cast<std::uint32_t>(crc32(0L, reinterpret_cast<const Bytef*>(raw.data()), static_cast<uInt>(raw.size())));
    if (raw.size() > kMax32 || zip.size() > kMax32 || name.size() > 0xffff)
      throw InvalidArgument("npz: member '" + name + "' is beyond ZIP's 32-bit limits (no ZIP64 here)");
    // The fields both headers share: version 2.0, no flags, deflate, 1980-01-01 00:00 (a fixed
    // time: the same inputs give the same bytes), CRC-32, sizes, name length.
    std::string common;
    put_le(common, 20, 2);
    put_le(common, 0, 2);
    put_le(common, 8, 2);
    put_le(common, 0, 2);
    put_le(common, (1 << 5) | 1, 2);
    put_le(common, crc, 4);
    put_le(common, packed.size(), 4);
    put_le(common, raw.size(), 4);
    put_le(common, name.size(), 2);
    put_le(common, 0, 2);  // extra field length
    const std::uint64_t offset = zip.size();
    put_le(zip, 0x04034b50, 4);
    zip += common + name + packed;
    put_le(central, 0x02014b50, 4);
    put_le(central, 20, 2);  // made by: version 2.0
    central += common;
    put_le(central, 0, 2);   // comment length
    put_le(central, 0, 2);   // disk number
    put_le(central, 0, 2);   // internal attributes
    put_le(central, 0, 4);   // external attributes
    put_le(central, offset, 4);
    central += name;
  }
  if (zip.size() + central.size() > kMax32) throw InvalidArgument("npz: archive beyond 4 GiB (no ZIP64 here)");
  const std::uint64_t cd_offset = zip.size();
  zip += central;
  put_le(zip, 0x06054b50, 4);
  put_le(zip, 0, 2);
  put_le(zip, 0, 2);
  put_le(zip, entries.size(), 2);
  put_le(zip, entries.size(), 2);
  put_le(zip, central.size(), 4);
  put_le(zip, cd_offset, 4);
  put_le(zip, 0, 2);
  return zip;
}

std::string base85(const std::string& bytes) {
  static constexpr char kAlphabet[] =
      "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz!#$%&()*+-;<=>?@^_`{|}~";
  std::string out;
  out.reserve(bytes.size() / 4 * 5 + 5);
  for (std::size_t i = 0; i < bytes.size(); i += 4) {
    const std::size_t n = std::min<std::size_t>(4, bytes.size() - i);
    std::uint32_t v = 0;
    for (std::size_t k = 0; k < 4; ++k)
      v = (v << 8) | (k < n ? static_cast<unsigned char>(bytes[i + k]) : 0u);
    char chunk[5];
    for (int k = 4; k >= 0; --k) {
      chunk[k] = kAlphabet[v % 85];
      v /= 85;
    }
    out.append(chunk, n + 1);  // a short last chunk keeps n + 1 characters (pad=False)
  }
  return out;
}

}  // namespace skyshade::calib::detail
