#include "skyshade/base/write_file.hpp"
#include "skyshade/calib/camera_model.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <sstream>

extern "C" {
#include <mrcal/mrcal.h>
}

#include "skyshade/error.hpp"
#include "skyshade/base/parse_number.hpp"
#include "skyshade/base/read_file.hpp"

namespace skyshade::calib {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr std::size_t kParserPadding = 256;
constexpr int kMaxKnotsPerAxis = 1000;
// mrcal 2.2's parser crashes (SIGSEGV) on a number 16 million digits long. No number, key or
// keyword in a camera model comes near this; strings (base64 optimization_inputs) are exempt.
constexpr std::size_t kMaxBareTokenChars = 1024;

// RAII over mrcal's malloc()ed cameramodel (flexible array member), as the reader returns it.
struct MrcalModelDeleter {
  void operator()(mrcal_cameramodel_t* model) const { mrcal_free_cameramodel(&model); }
};
using MrcalModelPtr = std::unique_ptr<mrcal_cameramodel_t, MrcalModelDeleter>;

std::string supported_names() {
  std::string out;
  for (const char* const* name = mrcal_supported_lensmodel_names(); *name != nullptr; ++name) {
    if (!out.empty()) out += ", ";
    out += *name;
  }
  return out;
}

// mrcal 2.2 assert()s (aborts the process) on splines outside this domain, in the first call
// that precomputes the spline (knots, project). Returns why `lensmodel` is outside, or "".
std::string lensmodel_domain_error(const mrcal_lensmodel_t& lensmodel) {
  if (lensmodel.type != MRCAL_LENSMODEL_SPLINED_STEREOGRAPHIC) return "";
  const auto& c = lensmodel.LENSMODEL_SPLINED_STEREOGRAPHIC__config;
  if (c.order != 2 && c.order != 3)
    return "spline order " + std::to_string(c.order) + " is not supported (mrcal 2.2: 2 or 3)";
  const int min_knots = c.order + 1;  // mrcal: quadratic needs 3 knots an axis, cubic 4
  if (c.Nx < min_knots || c.Ny < min_knots)
    return "Nx=" + std::to_string(c.Nx) + " Ny=" + std::to_string(c.Ny) + " knots; order " +
           std::to_string(c.order) + " needs at least " + std::to_string(min_knots) + " an axis";
  if (c.Nx > kMaxKnotsPerAxis || c.Ny > kMaxKnotsPerAxis)
    return "Nx=" + std::to_string(c.Nx) + " Ny=" + std::to_string(c.Ny) + " knots; at most " +
           std::to_string(kMaxKnotsPerAxis) + " an axis";
  if (c.fov_x_deg <= 0 || c.fov_x_deg >= 360)
    return "fov_x_deg=" + std::to_string(c.fov_x_deg) + " is outside (0, 360)";
  return "";
}

// mrcal 2.2 parses the spline's configuration into unsigned 16-bit fields: "fov_x_deg=-170"
// becomes 65366 and "fov_x_deg=65706" silently 170. Each field's text must be the number mrcal
// stored. Returns why not, or "".
std::string spline_config_text_error(const std::string& name, const mrcal_lensmodel_t& lensmodel) {
  if (lensmodel.type != MRCAL_LENSMODEL_SPLINED_STEREOGRAPHIC) return "";
  const auto& c = lensmodel.LENSMODEL_SPLINED_STEREOGRAPHIC__config;
  const std::pair<const char*, long> fields[] = {
      {"order", c.order}, {"Nx", c.Nx}, {"Ny", c.Ny}, {"fov_x_deg", c.fov_x_deg}};
  for (const auto& [key, stored] : fields) {
    const std::string tag = std::string("_") + key + "=";
    const std::size_t at = name.find(tag);
    if (at == std::string::npos) continue;  // mrcal accepted the name, so it is there
    const std::size_t begin = at + tag.size();
    const std::string text = name.substr(begin, name.find('_', begin) - begin);
    try {
      const std::int64_t value = base::parse_integer(text, key, 0, 65535);
      if (value == stored) continue;
    } catch (const ParseError&) {
    }
    return std::string(key) + "=" + text + " is not a whole number in [0, 65535] (mrcal 2.2 reads it as " +
           std::to_string(stored) + ")";
  }
  return "";
}

mrcal_lensmodel_t lensmodel_from_name(const std::string& name) {
  mrcal_lensmodel_t lensmodel{};
  if (!mrcal_lensmodel_from_name(&lensmodel, name.c_str()) ||
      !mrcal_lensmodel_type_is_valid(lensmodel.type)) {
    throw ParseError("unknown or badly configured lens model '" + name +
                     "'; mrcal 2.2 supports: " + supported_names());
  }
  if (const std::string why = spline_config_text_error(name, lensmodel); !why.empty())
    throw ParseError("lens model '" + name + "': " + why);
  if (const std::string why = lensmodel_domain_error(lensmodel); !why.empty())
    throw ParseError("lens model '" + name + "': " + why);
  return lensmodel;
}

std::string lensmodel_to_name(const mrcal_lensmodel_t& lensmodel) {
  char buffer[1024];
  if (!mrcal_lensmodel_name(buffer, sizeof buffer, &lensmodel)) {
    throw ParseError("mrcal could not name lens model type " +
                     std::to_string(static_cast<int>(lensmodel.type)));
  }
  return buffer;
}

bool all_finite(const double* values, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(values[i])) return false;
  return true;
}

// mrcal 2.2's parser runs past the end of its buffer on an unterminated string or comment
// (found under ASan). This lexical pre-scan refuses such text first, so that mrcal only ever
// sees input whose strings, comments and brackets all close.
void check_lexically_complete(std::string_view text, const std::string& source) {
  std::vector<char> open;
  std::size_t line = 1;
  std::size_t token_chars = 0;  // length of the bare token (number, keyword) being scanned
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (c == '\n') ++line;
    const bool bare = std::strchr(" \t\r\n#'\"{}[](),:", c) == nullptr;
    token_chars = bare ? token_chars + 1 : 0;
    if (token_chars > kMaxBareTokenChars)
      throw ParseError(source + ": garbled camera model: a token longer than " +
                       std::to_string(kMaxBareTokenChars) + " characters on line " + std::to_string(line));
    if (c == '#') {
      while (i < text.size() && text[i] != '\n') ++i;
      if (i < text.size()) ++line;
    } else if (c == '\'' || c == '"') {
      const std::size_t start_line = line;
      for (++i; i < text.size() && text[i] != c; ++i) {
        if (text[i] == '\\') ++i;
        else if (text[i] == '\n') ++line;
      }
      if (i >= text.size())
        throw ParseError(source + ": truncated camera model: unterminated string from line " +
                         std::to_string(start_line));
    } else if (c == '{' || c == '[' || c == '(') {
      open.push_back(c);
    } else if (c == '}' || c == ']' || c == ')') {
      const char expected = c == '}' ? '{' : (c == ']' ? '[' : '(');
      if (open.empty() || open.back() != expected)
        throw ParseError(source + ": garbled camera model: unbalanced '" + std::string(1, c) +
                         "' on line " + std::to_string(line));
      open.pop_back();
    }
  }
  if (!open.empty())
    throw ParseError(source + ": truncated camera model: " + std::to_string(open.size()) +
                     " unclosed bracket(s) at the end");
}

}  // namespace

void validate_lensmodel_name(const std::string& name) {
  try {
    lensmodel_from_name(name);
  } catch (const ParseError& e) {
    throw InvalidArgument(e.what());  // a name the caller gave, not file content
  }
}

std::string_view to_string(PointStatus status) {
  switch (status) {
    case PointStatus::kOk: return "ok";
    case PointStatus::kNotFinite: return "not_finite";
    case PointStatus::kBehindCamera: return "behind_camera";
    case PointStatus::kOutsideImager: return "outside_imager";
    case PointStatus::kOutsideKnots: return "outside_knots";
    case PointStatus::kFailed: return "failed";
  }
  return "unknown";
}

struct CameraModel::Impl {
  mrcal_lensmodel_t lensmodel{};
  std::string name;
  std::vector<double> intrinsics;
  std::array<double, 6> rt_cam_ref{};
  int width_px = 0;
  int height_px = 0;
  // mrcal's optimization_inputs (base-85 text of the .npz) and this camera's index in them; empty
  // when the model has none (loaded files: mrcal's C reader skips them).
  std::string optimization_inputs_b85;
  int icam_intrinsics = 0;
  // Splined models: the stereographic-u rectangle the knots fully define.
  double u_min[2] = {0, 0};
  double u_max[2] = {0, 0};

  bool splined() const { return lensmodel.type == MRCAL_LENSMODEL_SPLINED_STEREOGRAPHIC; }
  bool needs_positive_z() const {
    switch (lensmodel.type) {
      case MRCAL_LENSMODEL_STEREOGRAPHIC:
      case MRCAL_LENSMODEL_SPLINED_STEREOGRAPHIC:
      case MRCAL_LENSMODEL_LONLAT:
      case MRCAL_LENSMODEL_LATLON:
        return false;
      default:
        return true;
    }
  }

  // Finite is not enough (issue 28: fx 1e-320, k1 1e308 and extrinsics 1e308 loaded, and then
  // every projection was garbage or overflowed). The bounds are far outside any real lens
  // (focal lengths 1e-3..1e8 px, the centre within 100 imagers of the image, distortion and
  // spline values within 1e6) and any real rig (a rotation within 1e3 rad, a translation within
  // 1e8 m), so they refuse only nonsense.
  void check_magnitudes(const std::string& source) const {
    const double size = std::max(width_px, height_px);
    for (std::size_t i = 0; i < 2 && i < intrinsics.size(); ++i)
      if (!(intrinsics[i] >= 1e-3 && intrinsics[i] <= 1e8))
        throw ParseError(source + ": focal length " + std::string(i == 0 ? "fx" : "fy") + "=" +
                         format_value(intrinsics[i]) + " px is outside [1e-3, 1e8]");
    for (std::size_t i = 2; i < 4 && i < intrinsics.size(); ++i)
      if (!(std::abs(intrinsics[i]) <= 100 * size))
        throw ParseError(source + ": principal point " + std::string(i == 2 ? "cx" : "cy") + "=" +
                         format_value(intrinsics[i]) + " px is more than 100 imager widths away");
    for (std::size_t i = 4; i < intrinsics.size(); ++i)
      if (!(std::abs(intrinsics[i]) <= 1e6))
        throw ParseError(source + ": intrinsics[" + std::to_string(i) + "]=" + format_value(intrinsics[i]) +
                         " (a distortion or spline value) is outside [-1e6, 1e6]");
    for (std::size_t i = 0; i < 6; ++i)
      if (!(std::abs(rt_cam_ref[i]) <= (i < 3 ? 1e3 : 1e8)))
        throw ParseError(source + ": extrinsics rt_cam_ref[" + std::to_string(i) + "]=" + format_value(rt_cam_ref[i]) +
                         (i < 3 ? " rad is outside [-1e3, 1e3]" : " m is outside [-1e8, 1e8]"));
  }

  // Validates everything and precomputes the knot region. Called once per construction.
  void validate_and_prepare(const std::string& source) {
    const int expected = mrcal_lensmodel_num_params(&lensmodel);
    if (expected != static_cast<int>(intrinsics.size())) {
      throw ParseError(source + ": lens model " + name + " takes " + std::to_string(expected) +
                       " intrinsics, got " + std::to_string(intrinsics.size()));
    }
    for (std::size_t i = 0; i < intrinsics.size(); ++i) {
      if (!std::isfinite(intrinsics[i])) {
        throw ParseError(source + ": intrinsics[" + std::to_string(i) +
                         "] is not finite: " + format_value(intrinsics[i]));
      }
    }
    if (intrinsics.size() >= 2 && (intrinsics[0] <= 0 || intrinsics[1] <= 0)) {
      throw ParseError(source + ": focal lengths must be positive, got fx=" +
                       format_value(intrinsics[0]) + " fy=" + format_value(intrinsics[1]));
    }
    for (std::size_t i = 0; i < 6; ++i) {
      if (!std::isfinite(rt_cam_ref[i])) {
        throw ParseError(source + ": rt_cam_ref[" + std::to_string(i) +
                         "] is not finite: " + format_value(rt_cam_ref[i]));
      }
    }
    if (width_px <= 0 || height_px <= 0 || width_px > 1 << 20 || height_px > 1 << 20) {
      throw ParseError(source + ": bad imagersize " + std::to_string(width_px) + " x " +
                       std::to_string(height_px));
    }
    check_magnitudes(source);
    if (const std::string why = lensmodel_domain_error(lensmodel); !why.empty())
      throw ParseError(source + ": lens model " + name + ": " + why);
    if (splined()) {
      const auto& config = lensmodel.LENSMODEL_SPLINED_STEREOGRAPHIC__config;
      std::vector<double> ux(config.Nx), uy(config.Ny);
      if (!mrcal_knots_for_splined_models(ux.data(), uy.data(), &lensmodel)) {
        throw ParseError(source + ": mrcal could not place the knots of " + name);
      }
      // mrcal's own domain (mrcal.utils._splined_stereographic_domain): cubic splines leave
      // one knot out on each side; quadratic ones half a segment.
      if (config.order == 3) {
        u_min[0] = ux[1], u_max[0] = ux[config.Nx - 2];
        u_min[1] = uy[1], u_max[1] = uy[config.Ny - 2];
      } else if (config.order == 2) {
        u_min[0] = (ux[0] + ux[1]) / 2, u_max[0] = (ux[config.Nx - 2] + ux[config.Nx - 1]) / 2;
        u_min[1] = (uy[0] + uy[1]) / 2, u_max[1] = (uy[config.Ny - 2] + uy[config.Ny - 1]) / 2;
      } else {
        throw ParseError(source + ": splined models of order " + std::to_string(config.order) +
                         " are not supported (2 or 3)");
      }
    }
  }

  // The status of a ray before any projection is attempted.
  PointStatus ray_status(const double* p) const {
    if (!all_finite(p, 3)) return PointStatus::kNotFinite;
    const double norm = std::sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    if (!(norm > 0)) return PointStatus::kNotFinite;
    if (needs_positive_z()) {
      if (!(p[2] > 0)) return PointStatus::kBehindCamera;
    } else if (lensmodel.type == MRCAL_LENSMODEL_STEREOGRAPHIC || splined()) {
      // Stereographic: every ray except the one straight behind.
      if (!(norm + p[2] > 1e-12 * norm)) return PointStatus::kBehindCamera;
    }
    if (splined()) {
      const double scale = 2.0 / (norm + p[2]);
      const double u[2] = {p[0] * scale, p[1] * scale};
      for (int k = 0; k < 2; ++k)
        if (!(u[k] >= u_min[k] && u[k] <= u_max[k])) return PointStatus::kOutsideKnots;
    }
    return PointStatus::kOk;
  }

  bool inside_imager(const double* q) const {
    return q[0] >= -0.5 && q[0] <= width_px - 0.5 && q[1] >= -0.5 && q[1] <= height_px - 0.5;
  }

  void raw_project(const double* p, std::size_t n, double* q) const {
    if (n == 0) return;
    if (!mrcal_project(reinterpret_cast<mrcal_point2_t*>(q), nullptr, nullptr,
                       reinterpret_cast<const mrcal_point3_t*>(p), static_cast<int>(n), &lensmodel,
                       intrinsics.data())) {
      throw Error("mrcal_project failed for lens model " + name);
    }
  }

  void raw_unproject(const double* q, std::size_t n, double* v) const;
  void unproject_by_newton(const double* q, double* v) const;
};

// mrcal 2.2 cannot unproject CAHVORE; solve it here by Gauss-Newton on the stereographic
// parameterisation of the ray, with a numeric Jacobian of mrcal_project.
void CameraModel::Impl::unproject_by_newton(const double* q, double* v) const {
  const Impl& m = *this;
  const double fx = m.intrinsics[0], fy = m.intrinsics[1], cx = m.intrinsics[2],
               cy = m.intrinsics[3];
  // Pinhole seed, expressed as stereographic u.
  double px = (q[0] - cx) / fx, py = (q[1] - cy) / fy;
  double norm = std::sqrt(px * px + py * py + 1);
  double u[2] = {2 * px / (norm + 1), 2 * py / (norm + 1)};
  auto ray = [](const double* uu, double* out) {
    static constexpr double kUnitFxycxy[4] = {1, 1, 0, 0};
    mrcal_point3_t r;
    mrcal_unproject_stereographic(&r, nullptr, reinterpret_cast<const mrcal_point2_t*>(uu), 1,
                                  kUnitFxycxy);
    out[0] = r.x, out[1] = r.y, out[2] = r.z;
  };
  for (int iteration = 0; iteration < 50; ++iteration) {
    double p[3], qq[2];
    ray(u, p);
    m.raw_project(p, 1, qq);
    const double r0 = qq[0] - q[0], r1 = qq[1] - q[1];
    if (std::hypot(r0, r1) < 1e-10) break;
    double J[2][2];
    const double h = 1e-7;
    for (int k = 0; k < 2; ++k) {
      double uh[2] = {u[0], u[1]};
      uh[k] += h;
      double ph[3], qh[2];
      ray(uh, ph);
      m.raw_project(ph, 1, qh);
      J[0][k] = (qh[0] - qq[0]) / h;
      J[1][k] = (qh[1] - qq[1]) / h;
    }
    const double det = J[0][0] * J[1][1] - J[0][1] * J[1][0];
    if (!(std::abs(det) > 0)) break;
    u[0] -= (J[1][1] * r0 - J[0][1] * r1) / det;
    u[1] -= (-J[1][0] * r0 + J[0][0] * r1) / det;
  }
  ray(u, v);
}

void CameraModel::Impl::raw_unproject(const double* q, std::size_t n, double* v) const {
  if (n == 0) return;
  if (lensmodel.type == MRCAL_LENSMODEL_CAHVORE) {
    for (std::size_t i = 0; i < n; ++i) unproject_by_newton(q + 2 * i, v + 3 * i);
    return;
  }
  if (!mrcal_unproject(reinterpret_cast<mrcal_point3_t*>(v),
                       reinterpret_cast<const mrcal_point2_t*>(q), static_cast<int>(n),
                       &lensmodel, intrinsics.data())) {
    // mrcal reports failure for the whole batch; fall back to one at a time so that one bad
    // pixel does not poison the rest.
    for (std::size_t i = 0; i < n; ++i) {
      if (!mrcal_unproject(reinterpret_cast<mrcal_point3_t*>(v + 3 * i),
                           reinterpret_cast<const mrcal_point2_t*>(q + 2 * i), 1, &lensmodel,
                           intrinsics.data())) {
        v[3 * i] = v[3 * i + 1] = v[3 * i + 2] = kNaN;
      }
    }
  }
}

CameraModel::CameraModel(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
CameraModel::CameraModel(CameraModel&&) noexcept = default;
CameraModel& CameraModel::operator=(CameraModel&&) noexcept = default;
CameraModel::CameraModel(const CameraModel& other)
    : impl_(std::make_unique<Impl>(*other.impl_)) {}
CameraModel& CameraModel::operator=(const CameraModel& other) {
  if (this != &other) impl_ = std::make_unique<Impl>(*other.impl_);
  return *this;
}
CameraModel::~CameraModel() = default;

CameraModel CameraModel::load(const std::string& path) {
  return parse(read_regular_file(path, kMaxCameraModelBytes, "camera model"), path);
}

CameraModel CameraModel::parse(std::string_view text, const std::string& source_name) {
  if (text.find_first_not_of(" \t\r\n") == std::string_view::npos) {
    throw ParseError(source_name + ": empty camera model");
  }
  if (text.size() > kMaxCameraModelBytes) {
    throw ParseError(source_name + ": camera model too large (" + std::to_string(text.size()) +
                     " bytes, at most " + std::to_string(kMaxCameraModelBytes) + ")");
  }
  if (text.find('\0') != std::string_view::npos) {
    throw ParseError(source_name + ": camera model contains NUL bytes (binary file?)");
  }
  check_lexically_complete(text, source_name);
  // mrcal 2.2's parser reads past the end of its buffer (found under ASan) when a '#' comment
  // runs to the end without a newline: it scans for the '\n' beyond the NUL. Hand it a copy that
  // ends in a newline, NUL-terminated with padding for its look-ahead; embedded NULs were refused
  // above, so nothing is cut short.
  std::string padded(text);
  padded += '\n';
  padded.append(kParserPadding, '\0');
  MrcalModelPtr raw(mrcal_read_cameramodel_string(padded.c_str(), 0));
  if (!raw) {
    // mrcal explains the parse failure on stderr; say which file and what to check.
    const bool has_lensmodel = text.find("lensmodel") != std::string_view::npos;
    throw ParseError(source_name + ": not a valid mrcal .cameramodel (" +
                     (has_lensmodel ? std::string("garbled, truncated, or an unknown lens model; "
                                                  "mrcal 2.2 supports: ") +
                                          supported_names()
                                    : std::string("no 'lensmodel' key")) +
                     ")");
  }
  auto impl = std::make_unique<Impl>();
  impl->lensmodel = raw->lensmodel;
  impl->name = lensmodel_to_name(raw->lensmodel);
  const int nparams = mrcal_lensmodel_num_params(&raw->lensmodel);
  impl->intrinsics.assign(raw->intrinsics, raw->intrinsics + nparams);
  std::copy(raw->rt_cam_ref, raw->rt_cam_ref + 6, impl->rt_cam_ref.begin());
  impl->width_px = static_cast<int>(raw->imagersize[0]);
  impl->height_px = static_cast<int>(raw->imagersize[1]);
  impl->validate_and_prepare(source_name);
  return CameraModel(std::move(impl));
}

CameraModel CameraModel::from_parameters(const std::string& lensmodel,
                                         std::vector<double> intrinsics, int width_px,
                                         int height_px, const std::array<double, 6>& rt_cam_ref) {
  auto impl = std::make_unique<Impl>();
  impl->lensmodel = lensmodel_from_name(lensmodel);
  impl->name = lensmodel_to_name(impl->lensmodel);
  impl->intrinsics = std::move(intrinsics);
  impl->rt_cam_ref = rt_cam_ref;
  impl->width_px = width_px;
  impl->height_px = height_px;
  impl->validate_and_prepare("camera model " + lensmodel);
  return CameraModel(std::move(impl));
}

void CameraModel::save(const std::string& path) const {
  // Our own writer: mrcal 2.2's mrcal_write_cameramodel_file() prints with "%f", which keeps 6
  // decimals (a distortion of 4.398e-05 becomes 0.000044). %.17g round-trips every double.
  // Written to a temporary file and renamed, so a crash never leaves half a model.
  std::string text = "# written by skyshade\n{\n    'lensmodel':  '" + impl_->name + "',\n";
  text += "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n    'intrinsics': [";
  char buffer[40];
  for (double v : impl_->intrinsics) {
    std::snprintf(buffer, sizeof buffer, " %.17g,", v);
    text += buffer;
  }
  text += " ],\n    # extrinsics are rt_fromref\n    'extrinsics': [";
  for (double v : impl_->rt_cam_ref) {
    std::snprintf(buffer, sizeof buffer, " %.17g,", v);
    text += buffer;
  }
  text += " ],\n    'imagersize': [ " + std::to_string(impl_->width_px) + ", " +
          std::to_string(impl_->height_px) + " ],\n";
  // As mrcal's Python writes them (cameramodel.py, _write): the camera's index, then the archive
  // as a bytes literal. Base 85 has no quote or backslash: it goes in as it is.
  if (!impl_->optimization_inputs_b85.empty())
    text += "    'icam_intrinsics': " + std::to_string(impl_->icam_intrinsics) +
            ",\n    # mrcal's optimization_inputs: every observation of the solve, its state and settings\n"
            "    # (np.savez_compressed, base-85), for mrcal's uncertainty, residual and diff tools\n"
            "    'optimization_inputs': b'" + impl_->optimization_inputs_b85 + "',\n";
  text += "}\n";
  write_file_replacing(path, text, "camera model");
}

void CameraModel::set_optimization_inputs(std::string base85_npz, int icam_intrinsics) {
  static constexpr std::string_view kAlphabet =
      "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz!#$%&()*+-;<=>?@^_`{|}~";
  const std::size_t bad = base85_npz.find_first_not_of(kAlphabet);
  if (bad != std::string::npos)
    throw InvalidArgument("optimization_inputs: character " + std::to_string(bad) + " is not base 85");
  if (icam_intrinsics < 0)
    throw InvalidArgument("optimization_inputs: icam_intrinsics must be >= 0, got " + std::to_string(icam_intrinsics));
  impl_->optimization_inputs_b85 = std::move(base85_npz);
  impl_->icam_intrinsics = icam_intrinsics;
}

bool CameraModel::has_optimization_inputs() const { return !impl_->optimization_inputs_b85.empty(); }

std::string CameraModel::lensmodel_name() const { return impl_->name; }
int CameraModel::width_px() const { return impl_->width_px; }
int CameraModel::height_px() const { return impl_->height_px; }
const std::vector<double>& CameraModel::intrinsics() const { return impl_->intrinsics; }
const std::array<double, 6>& CameraModel::rt_cam_ref() const { return impl_->rt_cam_ref; }
bool CameraModel::is_splined() const { return impl_->splined(); }
bool CameraModel::supports_rays_behind() const { return !impl_->needs_positive_z(); }

void CameraModel::project(const double* p_cam_xyz, std::size_t n, double* q_uv,
                          PointStatus* status) const {
  // Gather the projectable rays, project them in one mrcal call, scatter back.
  std::vector<std::size_t> index;
  index.reserve(n);
  std::vector<double> p_ok;
  p_ok.reserve(3 * n);
  for (std::size_t i = 0; i < n; ++i) {
    const PointStatus s = impl_->ray_status(p_cam_xyz + 3 * i);
    if (status) status[i] = s;
    q_uv[2 * i] = q_uv[2 * i + 1] = kNaN;
    if (s == PointStatus::kOk) {
      index.push_back(i);
      p_ok.insert(p_ok.end(), p_cam_xyz + 3 * i, p_cam_xyz + 3 * i + 3);
    }
  }
  std::vector<double> q_ok(2 * index.size());
  impl_->raw_project(p_ok.data(), index.size(), q_ok.data());
  for (std::size_t k = 0; k < index.size(); ++k) {
    double* q = q_uv + 2 * index[k];
    q[0] = q_ok[2 * k], q[1] = q_ok[2 * k + 1];
    PointStatus s = PointStatus::kOk;
    if (!all_finite(q, 2)) {
      s = PointStatus::kFailed;
      q[0] = q[1] = kNaN;
    } else if (!impl_->inside_imager(q)) {
      s = PointStatus::kOutsideImager;
    }
    if (status) status[index[k]] = s;
  }
}

void CameraModel::unproject(const double* q_uv, std::size_t n, double* v_cam_xyz,
                            PointStatus* status) const {
  std::vector<std::size_t> index;
  index.reserve(n);
  std::vector<double> q_ok;
  q_ok.reserve(2 * n);
  for (std::size_t i = 0; i < n; ++i) {
    v_cam_xyz[3 * i] = v_cam_xyz[3 * i + 1] = v_cam_xyz[3 * i + 2] = kNaN;
    const bool finite = all_finite(q_uv + 2 * i, 2);
    if (status) status[i] = finite ? PointStatus::kOk : PointStatus::kNotFinite;
    if (finite) {
      index.push_back(i);
      q_ok.insert(q_ok.end(), q_uv + 2 * i, q_uv + 2 * i + 2);
    }
  }
  std::vector<double> v_ok(3 * index.size());
  impl_->raw_unproject(q_ok.data(), index.size(), v_ok.data());

  // Normalise, then verify: the ray must be one the model can represent and must project back.
  std::vector<double> q_back(2 * index.size());
  std::vector<PointStatus> ray(index.size());
  for (std::size_t k = 0; k < index.size(); ++k) {
    double* v = &v_ok[3 * k];
    const double norm = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (std::isfinite(norm) && norm > 0) {
      v[0] /= norm, v[1] /= norm, v[2] /= norm;
    } else {
      v[0] = v[1] = v[2] = kNaN;
    }
    ray[k] = impl_->ray_status(v);
  }
  impl_->raw_project(v_ok.data(), index.size(), q_back.data());
  for (std::size_t k = 0; k < index.size(); ++k) {
    const std::size_t i = index[k];
    const double* q = q_uv + 2 * i;
    const double error = std::hypot(q_back[2 * k] - q[0], q_back[2 * k + 1] - q[1]);
    PointStatus s;
    if (ray[k] == PointStatus::kNotFinite || ray[k] == PointStatus::kBehindCamera ||
        !(error <= kUnprojectRoundTripTolerance_px)) {
      s = PointStatus::kFailed;
    } else if (ray[k] == PointStatus::kOutsideKnots) {
      s = PointStatus::kOutsideKnots;
    } else if (!impl_->inside_imager(q)) {
      s = PointStatus::kOutsideImager;
    } else {
      s = PointStatus::kOk;
    }
    if (status) status[i] = s;
    if (has_value(s)) std::copy(v_ok.begin() + 3 * k, v_ok.begin() + 3 * k + 3, v_cam_xyz + 3 * i);
  }
}

std::vector<Eigen::Vector2d> CameraModel::project(const std::vector<Eigen::Vector3d>& p_cam,
                                                  std::vector<PointStatus>* status) const {
  std::vector<double> p(3 * p_cam.size()), q(2 * p_cam.size());
  for (std::size_t i = 0; i < p_cam.size(); ++i)
    for (int k = 0; k < 3; ++k) p[3 * i + k] = p_cam[i][k];
  std::vector<PointStatus> s(p_cam.size());
  project(p.data(), p_cam.size(), q.data(), s.data());
  std::vector<Eigen::Vector2d> out(p_cam.size());
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = {q[2 * i], q[2 * i + 1]};
  if (status) *status = std::move(s);
  return out;
}

std::vector<Eigen::Vector3d> CameraModel::unproject(const std::vector<Eigen::Vector2d>& q_px,
                                                    std::vector<PointStatus>* status) const {
  std::vector<double> q(2 * q_px.size()), v(3 * q_px.size());
  for (std::size_t i = 0; i < q_px.size(); ++i) q[2 * i] = q_px[i].x(), q[2 * i + 1] = q_px[i].y();
  std::vector<PointStatus> s(q_px.size());
  unproject(q.data(), q_px.size(), v.data(), s.data());
  std::vector<Eigen::Vector3d> out(q_px.size());
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = {v[3 * i], v[3 * i + 1], v[3 * i + 2]};
  if (status) *status = std::move(s);
  return out;
}

}  // namespace skyshade::calib
