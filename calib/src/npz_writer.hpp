#pragma once
// Private: the smallest writer of numpy's .npz (a ZIP of .npy files, deflated with zlib) and of
// Python's base64.b85encode, for the optimization_inputs mrcal's Python keeps in a .cameramodel
// (cameramodel.py: np.savez_compressed, then base64.b85encode). Written by hand because Debian
// 12 has no C/C++ library for .npy; see docs/DEPENDENCIES.md.
#include <cstdint>
#include <string>
#include <vector>

namespace skyshade::calib::detail {

// One array as np.save writes it: little-endian data, C order.
class NpyArray {
 public:
  static NpyArray f8(std::vector<double> values, std::vector<std::size_t> shape);
  static NpyArray i4(std::vector<std::int32_t> values, std::vector<std::size_t> shape);
  static NpyArray scalar(double v);
  static NpyArray scalar(bool v);
  // A unicode array ('<U' + the longest in code points); UTF-8 in, invalid bytes as U+FFFD.
  static NpyArray unicode(const std::vector<std::string>& values, std::vector<std::size_t> shape);
  static NpyArray scalar(const std::string& v);
  // mrcal stores None as '' (np.save cannot store None without pickling).
  static NpyArray none() { return scalar(std::string()); }

  // The .npy file: magic, version 1.0, the header dict padded to 64 bytes, the data.
  std::string npy() const;

 private:
  std::string descr_;
  std::vector<std::size_t> shape_;
  std::string data_;
};

struct NpzEntry {
  std::string name;  // the key, without ".npy"
  NpyArray array;
};

// A ZIP archive of NAME.npy members, each deflated (method 8, as np.savez_compressed). Throws
// InvalidArgument beyond ZIP's 32-bit limits (65535 members, 4 GiB), IoError if zlib fails.
std::string npz(const std::vector<NpzEntry>& entries);

// Python's base64.b85encode (RFC 1924 alphabet, no padding: a last chunk of n bytes gives n + 1
// characters). Its alphabet has no quote or backslash, so the text goes into b'...' as it is.
std::string base85(const std::string& bytes);

}  // namespace skyshade::calib::detail
