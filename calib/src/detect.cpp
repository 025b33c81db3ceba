// Tag and board detection (docs/DETECTION.md).
#include "skyshade/calib/detect.hpp"

#include <apriltag.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <thread>

#include <opencv2/aruco/charuco.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "apriltag_family.hpp"
#include "chessboard_detect.hpp"
#include "skyshade/base/parallel.hpp"
#include "skyshade/calib/board_pattern.hpp"
#include "skyshade/error.hpp"
#include "skyshade/base/read_file.hpp"
#include "kalibr_family.hpp"
#include "tag_refine.hpp"

namespace skyshade::calib {
namespace {

// ---- RAII around libapriltag ----
class AprilTagDetector {
 public:
  AprilTagDetector(const std::string& family, const DetectOptions& o, int border_bits = 1)
      : family_(family, border_bits) {
    td_ = apriltag_detector_create();
    if (!td_) throw Error("apriltag_detector_create failed");
    // bits_corrected sizes AprilTag's decode table; 1 keeps it small (36h11 at 2 costs ~100 MB).
    apriltag_detector_add_family_bits(td_, family_.get(), std::max(0, std::min(o.max_hamming, 2)));
    td_->quad_decimate = static_cast<float>(o.quad_decimate);
    td_->quad_sigma = static_cast<float>(o.quad_sigma);
    td_->nthreads = std::max(1, o.apriltag_threads);
    td_->refine_edges = o.refine == CornerRefine::kAprilTagEdges ? 1 : 0;
    td_->decode_sharpening = 0.25;
    td_->debug = 0;
  }
  ~AprilTagDetector() {
    if (td_) apriltag_detector_destroy(td_);  // before the family it references
  }
  AprilTagDetector(const AprilTagDetector&) = delete;
  AprilTagDetector& operator=(const AprilTagDetector&) = delete;

  apriltag_detector_t* get() const { return td_; }
  int border_cells() const { return family_->width_at_border; }

 private:
  detail::AprilTagFamily family_;
  apriltag_detector_t* td_ = nullptr;
};

struct DetectionsDeleter {
  void operator()(zarray_t* z) const {
    if (z) apriltag_detections_destroy(z);
  }
};

cv::Mat as_mat(const GrayImage& image) {
  return cv::Mat(image.height, image.width, CV_8UC1, const_cast<std::uint8_t*>(image.pixels.data()));
}

std::string size_text(std::uint64_t width, std::uint64_t height) {
  return std::to_string(width) + " x " + std::to_string(height) + " px";
}

void check_detectable_size(std::uint64_t width, std::uint64_t height, const std::string& what) {
  if (width < kMinDetectImageSide_px || height < kMinDetectImageSide_px)
    throw InvalidArgument(what + " is " + size_text(width, height) + ": too small to hold a tag (at least " +
                          size_text(kMinDetectImageSide_px, kMinDetectImageSide_px) + ")");
}

void check_image(const GrayImage& image) {
  if (image.width <= 0 || image.height <= 0 ||
      image.pixels.size() != static_cast<std::size_t>(image.width) * image.height)
    throw InvalidArgument("image " + std::to_string(image.width) + " x " + std::to_string(image.height) +
                          " with " + std::to_string(image.pixels.size()) + " bytes is empty or inconsistent");
}

// What detection needs beyond a consistent image: room for a tag.
void check_detectable(const GrayImage& image) {
  check_image(image);
  check_detectable_size(static_cast<std::uint64_t>(image.width), static_cast<std::uint64_t>(image.height), "image");
}

// ---- Image size from the file header, before anything is decoded ----
struct HeaderSize {
  std::uint64_t width = 0, height = 0;
};

std::uint64_t big_endian(const unsigned char* p, int n) {
  std::uint64_t v = 0;
  for (int k = 0; k < n; ++k) v = (v << 8) | p[k];
  return v;
}
std::uint64_t little_endian(const unsigned char* p, int n) {
  std::uint64_t v = 0;
  for (int k = n - 1; k >= 0; --k) v = (v << 8) | p[k];
  return v;
}

// Reads n bytes at offset; false past the end.
bool read_at(std::ifstream& f, std::uint64_t offset, unsigned char* out, std::size_t n) {
  f.clear();
  f.seekg(static_cast<std::streamoff>(offset));
  return static_cast<bool>(f.read(reinterpret_cast<char*>(out), static_cast<std::streamsize>(n)));
}

std::optional<HeaderSize> jpeg_size(std::ifstream& f) {
  unsigned char m[9];
  std::uint64_t at = 2;
  for (int segment = 0; segment < 4096 && read_at(f, at, m, 4); ++segment) {
    if (m[0] != 0xFF) return std::nullopt;
    const int marker = m[1];
    if (marker == 0xFF) { ++at; continue; }  // fill byte
    // SOF0..SOF15 except DHT (C4), JPG (C8), DAC (CC) hold the frame size.
    if (marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC) {
      if (!read_at(f, at, m, 9)) return std::nullopt;
      return HeaderSize{big_endian(m + 7, 2), big_endian(m + 5, 2)};
    }
    if (marker == 0xD9 || marker == 0xDA) return std::nullopt;  // end, or scan data before a frame
    at += 2 + big_endian(m + 2, 2);
  }
  return std::nullopt;
}

std::optional<HeaderSize> tiff_size(std::ifstream& f, bool little) {
  const auto get = [&](const unsigned char* p, int n) { return little ? little_endian(p, n) : big_endian(p, n); };
  unsigned char b[12];
  if (!read_at(f, 4, b, 4)) return std::nullopt;
  const std::uint64_t ifd = get(b, 4);
  if (!read_at(f, ifd, b, 2)) return std::nullopt;
  const std::uint64_t entries = get(b, 2);
  HeaderSize s;
  for (std::uint64_t e = 0; e < entries; ++e) {
    if (!read_at(f, ifd + 2 + 12 * e, b, 12)) return std::nullopt;
    const std::uint64_t tag = get(b, 2), type = get(b + 2, 2);
    const std::uint64_t value = type == 3 ? get(b + 8, 2) : get(b + 8, 4);  // SHORT or LONG
    if (tag == 256) s.width = value;
    if (tag == 257) s.height = value;
  }
  if (s.width == 0 && s.height == 0) return std::nullopt;
  return s;
}

std::optional<HeaderSize> pnm_size(std::ifstream& f) {
  f.clear();
  f.seekg(2);
  std::uint64_t v[2] = {0, 0};
  for (auto& x : v) {
    for (int c = f.get(); c != EOF; c = f.get()) {
      if (c == '#') {
        while (c != EOF && c != '\n') c = f.get();
      } else if (!std::isspace(c)) {
        f.unget();
        break;
      }
    }
    if (!(f >> x)) return std::nullopt;
  }
  return HeaderSize{v[0], v[1]};
}

// The image's size as its header states it, for the formats detection images come in;
// nullopt for other formats (OpenCV's own limit of 2^30 pixels then applies).
std::optional<HeaderSize> header_size(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  unsigned char h[26] = {};
  if (!f.read(reinterpret_cast<char*>(h), sizeof h)) f.clear();
  static constexpr unsigned char kPng[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1A, '\n'};
  if (std::equal(kPng, kPng + 8, h) && std::equal(h + 12, h + 16, "IHDR"))
    return HeaderSize{big_endian(h + 16, 4), big_endian(h + 20, 4)};
  if (h[0] == 0xFF && h[1] == 0xD8) return jpeg_size(f);
  if (h[0] == 'I' && h[1] == 'I' && h[2] == 42 && h[3] == 0) return tiff_size(f, true);
  if (h[0] == 'M' && h[1] == 'M' && h[2] == 0 && h[3] == 42) return tiff_size(f, false);
  if (h[0] == 'B' && h[1] == 'M') {
    const auto height = static_cast<std::int32_t>(little_endian(h + 22, 4));  // negative: top-down
    return HeaderSize{little_endian(h + 18, 4), static_cast<std::uint64_t>(std::abs(std::int64_t{height}))};
  }
  if (h[0] == 'P' && h[1] >= '1' && h[1] <= '6') return pnm_size(f);
  return std::nullopt;
}

// Refuses, before decoding, an image too large for the pixel cap or too small for a tag.
void check_header_size(const std::string& path, std::uint64_t max_pixels) {
  const std::optional<HeaderSize> s = header_size(path);
  if (!s) return;
  const std::string what = "image '" + path + "'";
  // Both sides first: a product of two huge sides would overflow.
  if (s->width > max_pixels || s->height > max_pixels || s->width * s->height > max_pixels)
    throw LimitExceeded("max_image_pixels", what + " is " + size_text(s->width, s->height) +
                                                ", more than the limit of " + std::to_string(max_pixels) + " pixels");
  check_detectable_size(s->width, s->height, what);
}

// AprilTag's detections that pass the options, in the project's pixel convention (of the image
// AprilTag was given).
std::vector<TagDetection> from_apriltag(zarray_t* dets, const DetectOptions& o) {
  std::vector<TagDetection> out;
  if (!dets) return out;
  for (int i = 0; i < zarray_size(dets); ++i) {
    apriltag_detection_t* d = nullptr;
    zarray_get(dets, i, &d);
    if (d->hamming > o.max_hamming || static_cast<double>(d->decision_margin) < o.min_decision_margin) continue;
    TagDetection t;
    t.id = d->id;
    t.hamming = d->hamming;
    t.decision_margin = static_cast<double>(d->decision_margin);
    // AprilTag's (0,0) is the top-left pixel's corner; ours is its centre.
    for (int k = 0; k < 4; ++k) t.corners_px[static_cast<std::size_t>(k)] = {d->p[k][0] - 0.5, d->p[k][1] - 0.5};
    out.push_back(t);
  }
  return out;
}

void sort_detections(std::vector<TagDetection>& tags) {
  std::sort(tags.begin(), tags.end(), [](const TagDetection& a, const TagDetection& b) {
    return a.id != b.id ? a.id < b.id : a.corners_px[0].x() < b.corners_px[0].x();
  });
}

std::vector<TagDetection> run_apriltag(const GrayImage& image, const AprilTagDetector& det,
                                       const DetectOptions& o) {
  image_u8_t im{image.width, image.height, image.width, const_cast<std::uint8_t*>(image.pixels.data())};
  std::unique_ptr<zarray_t, DetectionsDeleter> dets(apriltag_detector_detect(det.get(), &im));
  std::vector<TagDetection> out = from_apriltag(dets.get(), o);
  sort_detections(out);
  return out;
}

// Refines in place; ok per corner (all true for kNone).
std::vector<std::array<bool, 4>> refine(const GrayImage& image, std::vector<TagDetection>& tags,
                                        int border_cells, const DetectOptions& o) {
  std::vector<std::array<bool, 4>> ok(tags.size(), {true, true, true, true});
  if (o.refine == CornerRefine::kEdgeFit) {
    for (std::size_t i = 0; i < tags.size(); ++i)
      detail::refine_tag_corners_edgefit(image, tags[i].corners_px, border_cells, o.edge_degree, ok[i]);
  } else if (o.refine == CornerRefine::kCornerSubPix && !tags.empty()) {
    std::vector<cv::Point2f> pts;
    for (const auto& t : tags)
      for (const auto& c : t.corners_px) pts.emplace_back(static_cast<float>(c.x()), static_cast<float>(c.y()));
    cv::cornerSubPix(as_mat(image), pts, cv::Size(3, 3), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 40, 0.001));
    for (std::size_t i = 0; i < tags.size(); ++i)
      for (std::size_t k = 0; k < 4; ++k) tags[i].corners_px[k] = {pts[4 * i + k].x, pts[4 * i + k].y};
  }
  return ok;
}

// Signed area of the quad (image coordinates, y down): AprilTag's corner order on a tag seen
// from its printed side winds one way; a mirrored view winds the other.
double quad_winding(const std::array<Eigen::Vector2d, 4>& c) {
  double a = 0;
  for (int i = 0; i < 4; ++i) {
    const auto& p = c[static_cast<std::size_t>(i)];
    const auto& q = c[static_cast<std::size_t>((i + 1) % 4)];
    a += p.x() * q.y() - q.x() * p.y();
  }
  return 0.5 * a;
}

bool inside(const GrayImage& image, const Eigen::Vector2d& c) {
  return c.x() >= 0 && c.y() >= 0 && c.x() <= image.width - 1 && c.y() <= image.height - 1;
}

GridObservation empty_observation(const BoardDefinition& b) {
  GridObservation g;
  g.points.assign(static_cast<std::size_t>(b.width_n) * b.height_n, Eigen::Vector3d(-1, -1, -1));
  return g;
}

// Kalibr's corner squares: libapriltag on each pass image (kalibr_family.hpp), a tag kept from
// the first pass that finds it. An id seen twice within one pass is passed on twice, so the
// duplicate rule below refuses it.
std::vector<TagDetection> run_apriltag_passes(const GrayImage& image, const AprilTagDetector& det,
                                              const DetectOptions& o) {
  std::vector<TagDetection> out;
  std::set<int> seen;
  for (const detail::KalibrPass& pass : detail::kalibr_passes()) {
    double sx = 1, sy = 1;
    const GrayImage pi = detail::kalibr_pass_image(image, pass, &sx, &sy);
    std::vector<TagDetection> tags = run_apriltag(pi, det, o);
    std::set<int> here;
    for (auto& t : tags) {
      if (seen.count(t.id)) continue;
      here.insert(t.id);
      detail::kalibr_pass_corners_to_image(t.corners_px, sx, sy, pass.erode);
      out.push_back(t);
    }
    seen.insert(here.begin(), here.end());
  }
  return out;
}

// mrcal weight of a Kalibr corner whose saddle refinement diverged (AprilTag's corner kept).
constexpr double kDivergedSaddleWeight = 1.0 / 16;

GridObservation detect_aprilgrid(const GrayImage& image, const BoardDefinition& b, const DetectOptions& o) {
  GridObservation g = empty_observation(b);
  AprilTagDetector det(b.family, o, b.border_bits);
  std::vector<TagDetection> tags = b.corner_squares ? run_apriltag_passes(image, det, o) : run_apriltag(image, det, o);
  // Duplicated ids: which one is the board's cannot be told; refuse them all.
  std::map<int, int> count;
  for (const auto& t : tags) ++count[t.id];
  std::vector<TagDetection> kept;
  int mirrored = 0, off_board = 0, duplicated = 0;
  for (const auto& t : tags) {
    if (count[t.id] > 1) {
      ++duplicated;
      continue;
    }
    if (aprilgrid_corner_indices(b, t.id)[0] < 0) {
      ++off_board;
      continue;
    }
    // AprilTag's corners (bottom-left, bottom-right, top-right, top-left of the printed tag)
    // have negative signed area in y-down image coordinates when seen from the printed side.
    if (quad_winding(t.corners_px) > 0) {
      ++mirrored;
      continue;
    }
    kept.push_back(t);
  }
  if (duplicated) g.notes.push_back(std::to_string(duplicated) + " detections with duplicated ids refused");
  if (off_board) g.notes.push_back(std::to_string(off_board) + " tags not on this board ignored");
  if (mirrored) g.notes.push_back(std::to_string(mirrored) + " tags seen mirrored refused");
  g.tags_rejected = duplicated + off_board + mirrored;
  if (mirrored > 0 && mirrored >= static_cast<int>(kept.size())) {
    g.mirrored = true;
    g.notes.push_back("the board is seen mirrored: every point refused");
    g.tags_rejected += static_cast<int>(kept.size());
    return g;
  }
  std::vector<std::array<bool, 4>> ok;
  const bool saddles = b.corner_squares && o.refine != CornerRefine::kNone && o.refine != CornerRefine::kAprilTagEdges;
  if (saddles) {
    // Every corner is an X-junction with a corner square: refined as a saddle (the edge fit's
    // edges end in the squares).
    ok.assign(kept.size(), {true, true, true, true});
    detail::refine_saddle_corners(image, kept, det.border_cells(), ok);
  } else {
    ok = refine(image, kept, det.border_cells(), o);
  }
  for (std::size_t i = 0; i < kept.size(); ++i) {
    const auto idx = aprilgrid_corner_indices(b, kept[i].id);
    for (std::size_t k = 0; k < 4; ++k) {
      const auto& c = kept[i].corners_px[k];
      // Not refined (a thin, foreshortened border, a fit that scatters): AprilTag's own corner,
      // measured better than dropping it (a lost tag) unless it lies outside the image. A
      // saddle that diverged (on the real Kalibr board: the screw-covered outer corners) keeps
      // AprilTag's corner with weight 1/16 (mrcal: 16x the pixel sigma), as it can be 4-6 px off:
      // at weight 1 it doubled the cross-validation difference; at 1/16 the calibration is
      // unchanged (DETECTION.md "Kalibr AprilGrid").
      if (!ok[i][k] && !inside(image, c)) continue;
      g.points[static_cast<std::size_t>(idx[k])] = {c.x(), c.y(), !ok[i][k] && saddles ? kDivergedSaddleWeight : 1.0};
    }
  }
  g.tags_found = static_cast<int>(kept.size());
  return g;
}

int aruco_dictionary(const std::string& family) {
  if (family == "tag36h11") return cv::aruco::DICT_APRILTAG_36h11;
  if (family == "tag25h9") return cv::aruco::DICT_APRILTAG_25h9;
  if (family == "tag16h5") return cv::aruco::DICT_APRILTAG_16h5;
  throw InvalidArgument("unknown marker family '" + family + "'");
}

GridObservation detect_charuco(const GrayImage& image, const BoardDefinition& b, const DetectOptions& o) {
  GridObservation g = empty_observation(b);
  cv::Ptr<cv::aruco::Dictionary> dict = cv::aruco::getPredefinedDictionary(aruco_dictionary(b.family));
  cv::Ptr<cv::aruco::CharucoBoard> board = cv::aruco::CharucoBoard::create(
      b.cols, b.rows, static_cast<float>(b.square_size_m), static_cast<float>(b.tag_size_m), dict);
  for (std::size_t i = 0; i < board->ids.size(); ++i) board->ids[i] = b.first_id + static_cast<int>(i);
  cv::Ptr<cv::aruco::DetectorParameters> params = cv::aruco::DetectorParameters::create();
  params->cornerRefinementMethod = cv::aruco::CORNER_REFINE_NONE;
  std::vector<std::vector<cv::Point2f>> corners;
  std::vector<int> ids;
  const cv::Mat img = as_mat(image);
  cv::aruco::detectMarkers(img, board->dictionary, corners, ids, params);
  // Duplicated ids cannot be attributed: drop them.
  std::map<int, int> count;
  for (int id : ids) ++count[id];
  std::vector<std::vector<cv::Point2f>> kc;
  std::vector<int> kid;
  int off = 0, dup = 0;
  for (std::size_t i = 0; i < ids.size(); ++i) {
    if (count[ids[i]] > 1) { ++dup; continue; }
    if (ids[i] < b.first_id || ids[i] >= b.first_id + static_cast<int>(board->ids.size())) { ++off; continue; }
    kc.push_back(corners[i]);
    kid.push_back(ids[i]);
  }
  g.tags_rejected = off + dup;
  if (dup) g.notes.push_back(std::to_string(dup) + " markers with duplicated ids refused");
  if (kid.empty()) return g;
  std::vector<cv::Point2f> cc;
  std::vector<int> cid;
  cv::aruco::interpolateCornersCharuco(kc, kid, img, board, cc, cid, cv::noArray(), cv::noArray(), 2);
  g.tags_found = static_cast<int>(kid.size());
  if (cc.empty()) return g;
  // Saddle refinement with a window that stays inside the white margin around the markers.
  if (o.refine != CornerRefine::kNone) {
    const double frac = std::clamp(0.45 * (b.square_size_m - b.tag_size_m) / b.square_size_m, 0.05, 0.3);
    detail::refine_saddles(img, cc, detail::saddle_half_window(cc, frac, o.saddle_half_window_px));
  }
  // OpenCV's chessboard corner k sits at ((k % w) + 1, (k / w) + 1) squares: our lattice index k.
  for (std::size_t i = 0; i < cc.size(); ++i)
    if (cid[i] >= 0 && cid[i] < b.width_n * b.height_n)
      g.points[static_cast<std::size_t>(cid[i])] = {static_cast<double>(cc[i].x), static_cast<double>(cc[i].y), 1.0};
  return g;
}

}  // namespace

const char* to_string(CornerRefine refine) {
  switch (refine) {
    case CornerRefine::kNone: return "none";
    case CornerRefine::kEdgeFit: return "edgefit";
    case CornerRefine::kCornerSubPix: return "cornersubpix";
    case CornerRefine::kAprilTagEdges: return "apriltag-edges";
  }
  return "?";
}

CornerRefine corner_refine_from_string(const std::string& name) {
  if (name == "none") return CornerRefine::kNone;
  if (name == "edgefit") return CornerRefine::kEdgeFit;
  if (name == "cornersubpix") return CornerRefine::kCornerSubPix;
  if (name == "apriltag-edges") return CornerRefine::kAprilTagEdges;
  throw InvalidArgument("unknown corner refinement '" + name + "' (none, edgefit, cornersubpix, apriltag-edges)");
}

void DetectOptions::validate() const {
  if (threads < 0 || threads > 256) throw InvalidArgument("detect threads must be 0..256, got " + std::to_string(threads));
  if (apriltag_threads < 1 || apriltag_threads > 256)
    throw InvalidArgument("apriltag_threads must be 1..256, got " + std::to_string(apriltag_threads));
  if (!(quad_decimate >= 1 && quad_decimate <= 8))
    throw InvalidArgument("quad_decimate must be in [1, 8], got " + format_value(quad_decimate));
  if (!(quad_sigma >= 0 && quad_sigma <= 10))
    throw InvalidArgument("quad_sigma must be in [0, 10], got " + format_value(quad_sigma));
  if (max_hamming < 0 || max_hamming > 2) throw InvalidArgument("max_hamming must be 0..2, got " + std::to_string(max_hamming));
  if (!std::isfinite(min_decision_margin)) throw InvalidArgument("min_decision_margin must be finite");
  if (edge_degree < 1 || edge_degree > 4) throw InvalidArgument("edge_degree must be 1..4, got " + std::to_string(edge_degree));
  if (max_image_pixels < std::uint64_t{kMinDetectImageSide_px} * kMinDetectImageSide_px)
    throw InvalidArgument("max_image_pixels must be at least " +
                          std::to_string(kMinDetectImageSide_px * kMinDetectImageSide_px) + ", got " +
                          std::to_string(max_image_pixels));
  if (saddle_half_window_px < 0 || saddle_half_window_px > 50)
    throw InvalidArgument("saddle_half_window_px must be 0..50, got " + std::to_string(saddle_half_window_px));
}

int GridObservation::npoints() const {
  return static_cast<int>(std::count_if(points.begin(), points.end(), [](const Eigen::Vector3d& p) { return p.z() >= 0; }));
}

GrayImage load_gray_image(const std::string& path) { return load_gray_image(path, resource_limits().max_image_pixels); }

GrayImage load_gray_image(const std::string& path, std::uint64_t max_pixels) {
  {
    require_regular_file(path, "image");  // not a directory, FIFO or device
    std::ifstream f(path, std::ios::binary);
    if (!f) throw IoError("cannot open image '" + path + "'");
    char c;
    if (!f.get(c)) throw ParseError("image '" + path + "' is empty");
  }
  check_header_size(path, max_pixels);
  cv::Mat m;
  try {
    m = cv::imread(path, cv::IMREAD_GRAYSCALE);
  } catch (const cv::Exception& e) {
    throw ParseError("image '" + path + "' cannot be decoded: " + e.what());
  }
  if (m.empty()) throw ParseError("image '" + path + "' is not an image OpenCV can decode (corrupt or unknown format)");
  // Again after decoding: formats without a header probe, and headers that lied.
  if (static_cast<std::uint64_t>(m.cols) * static_cast<std::uint64_t>(m.rows) > max_pixels)
    throw LimitExceeded("max_image_pixels", "image '" + path + "' is " +
                                                size_text(static_cast<std::uint64_t>(m.cols), static_cast<std::uint64_t>(m.rows)) +
                                                ", more than the limit of " + std::to_string(max_pixels) + " pixels");
  check_detectable_size(static_cast<std::uint64_t>(m.cols), static_cast<std::uint64_t>(m.rows), "image '" + path + "'");
  GrayImage g;
  g.width = m.cols;
  g.height = m.rows;
  g.pixels.resize(static_cast<std::size_t>(m.cols) * m.rows);
  for (int y = 0; y < m.rows; ++y) std::copy_n(m.ptr<std::uint8_t>(y), m.cols, g.pixels.data() + static_cast<std::size_t>(y) * m.cols);
  return g;
}

void save_gray_image(const GrayImage& image, const std::string& path) {
  check_image(image);
  bool ok = false;
  try {
    ok = cv::imwrite(path, as_mat(image));
  } catch (const cv::Exception& e) {
    throw IoError("cannot write '" + path + "': " + e.what());
  }
  if (!ok) throw IoError("cannot write '" + path + "'");
}

std::vector<TagDetection> detect_tags(const GrayImage& image, const std::string& family, const DetectOptions& o) {
  o.validate();
  check_detectable(image);
  AprilTagDetector det(family, o);
  std::vector<TagDetection> tags = run_apriltag(image, det, o);
  refine(image, tags, det.border_cells(), o);
  return tags;
}

// ---- TagDetector ----
struct TagDetector::Impl {
  Impl(const std::string& f, const DetectOptions& o) : family(f), options((o.validate(), o)), det(f, o) {}
  std::string family;
  DetectOptions options;
  AprilTagDetector det;
};

TagDetector::TagDetector(const std::string& family, const DetectOptions& options)
    : impl_(std::make_unique<Impl>(family, options)) {}
TagDetector::~TagDetector() = default;
TagDetector::TagDetector(TagDetector&&) noexcept = default;
TagDetector& TagDetector::operator=(TagDetector&&) noexcept = default;
const std::string& TagDetector::family() const { return impl_->family; }

std::vector<TagDetection> TagDetector::detect(const GrayImage& image) {
  check_detectable(image);
  std::vector<TagDetection> tags = run_apriltag(image, impl_->det, impl_->options);
  refine(image, tags, impl_->det.border_cells(), impl_->options);
  return tags;
}

std::vector<PixelRect> merge_windows(std::vector<PixelRect> windows, int width, int height) {
  std::vector<PixelRect> clipped;
  for (const PixelRect& r : windows) {
    // In 64 bits: a window from a wild prediction may hold any int.
    const std::int64_t x0 = std::max<std::int64_t>(0, r.x0), y0 = std::max<std::int64_t>(0, r.y0);
    const std::int64_t x1 = std::min<std::int64_t>(width, std::int64_t{r.x0} + std::max(0, r.width));
    const std::int64_t y1 = std::min<std::int64_t>(height, std::int64_t{r.y0} + std::max(0, r.height));
    if (x1 > x0 && y1 > y0)
      clipped.push_back({static_cast<int>(x0), static_cast<int>(y0), static_cast<int>(x1 - x0), static_cast<int>(y1 - y0)});
  }
  const auto overlap = [](const PixelRect& a, const PixelRect& b) {
    return a.x0 < b.x0 + b.width && b.x0 < a.x0 + a.width && a.y0 < b.y0 + b.height && b.y0 < a.y0 + a.height;
  };
  for (bool merged = true; merged;) {  // n is a handful of tags: quadratic is fine
    merged = false;
    for (std::size_t i = 0; i < clipped.size() && !merged; ++i)
      for (std::size_t j = i + 1; j < clipped.size() && !merged; ++j) {
        if (!overlap(clipped[i], clipped[j])) continue;
        PixelRect& a = clipped[i];
        const PixelRect& b = clipped[j];
        const int x1 = std::max(a.x0 + a.width, b.x0 + b.width), y1 = std::max(a.y0 + a.height, b.y0 + b.height);
        a.x0 = std::min(a.x0, b.x0), a.y0 = std::min(a.y0, b.y0);
        a.width = x1 - a.x0, a.height = y1 - a.y0;
        clipped.erase(clipped.begin() + static_cast<std::ptrdiff_t>(j));
        merged = true;
      }
  }
  return clipped;
}

std::vector<TagDetection> TagDetector::detect_in(const GrayImage& image, const std::vector<PixelRect>& windows) {
  check_image(image);
  std::vector<TagDetection> tags;
  for (const PixelRect& r : merge_windows(windows, image.width, image.height)) {
    if (r.width < kMinDetectImageSide_px || r.height < kMinDetectImageSide_px) continue;  // 3.3 crashes on tiny images
    // The crop as a view into the frame: AprilTag reads through the stride and writes nothing.
    image_u8_t crop{r.width, r.height, image.width,
                    const_cast<std::uint8_t*>(image.pixels.data()) + static_cast<std::size_t>(r.y0) * image.width + r.x0};
    std::unique_ptr<zarray_t, DetectionsDeleter> dets(apriltag_detector_detect(impl_->det.get(), &crop));
    for (TagDetection& t : from_apriltag(dets.get(), impl_->options)) {
      for (Eigen::Vector2d& c : t.corners_px) c += Eigen::Vector2d(r.x0, r.y0);
      tags.push_back(t);
    }
  }
  sort_detections(tags);
  refine(image, tags, impl_->det.border_cells(), impl_->options);
  return tags;
}

GridObservation detect_board(const GrayImage& image, const BoardDefinition& board, const DetectOptions& o) {
  o.validate();
  check_detectable(image);
  const BoardDefinition b = finalize_board(board);
  switch (b.layout) {
    case BoardLayout::kAprilGrid: return detect_aprilgrid(image, b, o);
    case BoardLayout::kChessboard: return detail::detect_chessboard(image, b, o);
    case BoardLayout::kCharuco: return detect_charuco(image, b, o);
  }
  return empty_observation(b);
}

std::vector<GridObservation> detect_board_images(const std::vector<std::string>& paths,
                                                 const BoardDefinition& board, const DetectOptions& o,
                                                 const DetectProgress& progress) {
  o.validate();
  const BoardDefinition b = finalize_board(board);
  std::vector<GridObservation> out(paths.size());
  std::vector<std::exception_ptr> errors(paths.size());
  std::atomic<bool> failed{false};
  std::size_t done = 0;
  std::mutex mutex;
  // Each image's error is kept at its index, so the one reported is the first failing image's
  // whatever the threads' timing; after a failure the images not yet started are skipped.
  parallel_for(paths.size(), resolve_threads(o.threads), [&](std::size_t i) {
    if (failed) return;
    try {
      out[i] = detect_board(load_gray_image(paths[i], o.max_image_pixels), b, o);
      out[i].image = paths[i];
    } catch (...) {
      errors[i] = std::current_exception();
      failed = true;
    }
    const std::lock_guard<std::mutex> lock(mutex);
    ++done;
    if (progress) progress(done, paths.size());
  });
  for (auto& e : errors)
    if (e) std::rethrow_exception(e);
  return out;
}

}  // namespace skyshade::calib
