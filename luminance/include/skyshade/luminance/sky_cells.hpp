#pragma once
// Sky radiance -> S_i per dome cell, the sun as its own light, and SH9 of the rest.
//
// S_i is the integral of radiance over cell i (cd/m^2 * sr = lux): the illuminance the cell
// alone gives a surface facing it (docs/LUMINANCE.md). The sun is detected, measured and taken
// out of the cells (Radiance's 5-phase idea); the sky behind its disc is filled in from the
// ring around it.
//
// Per camera pose, SkyTable is built once: each sample pixel's solid angle (from unprojected
// pixel corners) split exactly between the cells its footprint covers (boundary pixels are
// subsampled), and the horizon / skyline mask. Per frame, measure_sky() is one streaming pass
// over the image plus a small window around the sun.
#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "skyshade/calib/camera_model.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/luminance/image.hpp"
#include "skyshade/luminance/radiometry.hpp"

namespace skyshade::luminance {

// Colour filter array of raw sensor frames. None: frames are RGB (or mono) already.
enum class Cfa { None, RGGB, GRBG, GBRG, BGGR };
// "none", "RGGB", "GRBG", "GBRG", "BGGR"; throws InvalidArgument naming the text.
Cfa cfa_from_string(const std::string& text);
const char* to_string(Cfa cfa);

// How a table at stride s > 1 reads the image (docs/LUMINANCE.md "Every pixel counts"):
//  Blocks (the default): one sample per s x s block of pixels (superpixels with a CFA), its
//    footprint the whole block; the per-frame paths reduce each block to its per-channel mean
//    (every pixel's light, read once, in one streaming pass) before merging and reducing.
//  Points: one pixel per s x s block (the one at (s/2, s/2)) stands for its footprint; faster
//    to merge but it drops the rest of the light (s x the photon-noise floor). For comparison.
// At stride 1 both are the same every-pixel table.
enum class Sampling { Blocks, Points };
// "blocks", "points"; throws InvalidArgument naming the text.
Sampling sampling_from_string(const std::string& text);
const char* to_string(Sampling sampling);

struct SkyTableOptions {
  // Raw Bayer frames: the table works on 2x2 superpixels (R, mean of the two G, B), one RGB
  // sample per quad, without demosaicing; its image is (W/2) x (H/2) and its pixel (x, y) is the
  // imager's quad centred at (2x + 0.5, 2y + 0.5). A stride then counts superpixels.
  Cfa cfa = Cfa::None;
  int stride_px = 1;             // one sample per stride x stride block (1 = every pixel)
  Sampling sampling = Sampling::Blocks;  // at stride > 1: block means or point samples
  // Bayer block means: a block's R and B pixels sit half a raw pixel off its centre (G is
  // centred); true moves their merged means to the centre by interpolating towards the
  // neighbouring block (false: the uncentred means, for comparison). docs/LUMINANCE.md.
  bool centre_bayer_blocks = true;
  int boundary_subsamples = 8;   // finest split per axis (to a power of 2) of footprints straddling a cell edge or the mask
  int unproject_grid_px = 4;     // exact mrcal unprojection every this many px, bilinear between
  double min_elevation_deg = 0;  // rays below are not sky
  // Skyline (deg) at equally spaced azimuths from north, clockwise; below it is not sky.
  std::vector<double> horizon_elevation_deg;
  void validate() const;  // throws InvalidArgument
};

// The largest stride in {1, 2, 4} whose sample spacing at the image centre stays within
// max_spacing_deg (a 2x2 superpixel counts as 2 px with a CFA). bench_luminance: stride 4 on the
// 2048-px, 200-deg fisheye (0.53 deg spacing) keeps S_i within 0.089 % RMS / 0.47 % worst over
// all 15 CIE skies x 6 sun elevations, at a quarter of stride 2's time; the sun window is
// measured at full resolution whatever the stride.
int auto_stride_px(const calib::CameraModel& model, Cfa cfa = Cfa::None, double max_spacing_deg = 0.6);

struct BracketWorkspace;

struct SkyTableStats {
  std::size_t samples = 0;           // sample pixels that see sky
  std::size_t boundary_samples = 0;  // of which split between cells / the horizon
  std::size_t runs = 0;              // interior runs (consecutive samples in one cell)
  double build_s = 0;
};

// Where accumulate_bracket's time went, per call (the last one with this workspace).
struct BracketTimings {
  double gather_s = 0;  // pixel list + gathering samples (point tables) / block means (block tables)
  double merge_s = 0;   // merge_bracket of the gathered samples
  double reduce_s = 0;  // weighting into the cells
};

class SkyTable {
 public:
  // Throws InvalidArgument (options, R_enu_cam not a rotation, image too large).
  static SkyTable build(const calib::CameraModel& model, const Eigen::Matrix3d& R_enu_cam,
                        const Dome& dome, const SkyTableOptions& options = {});

  const Dome& dome() const { return dome_; }
  const calib::CameraModel& model() const { return model_; }
  // The images the table reads: the imager's size, or its superpixels' for a Bayer table.
  int width_px() const { return width_; }
  int height_px() const { return height_; }
  // Table pixel -> imager pixel (the superpixel's centre for a Bayer table).
  Eigen::Vector2d imager_px(double x, double y) const { return {scale_ * x + offset_, scale_ * y + offset_}; }
  const Eigen::Matrix3d& R_enu_cam() const { return R_enu_cam_; }
  const SkyTableOptions& options() const { return options_; }
  const SkyTableStats& stats() const { return stats_; }
  // Solid angle of each cell that the camera sees as sky, and that over the cell's own.
  const std::vector<double>& seen_solid_angle_sr() const { return seen_sr_; }
  double coverage(std::size_t cell) const;
  // Per-cell integrals of each real SH basis function (l <= 2) over the seen part: with them,
  // SH9 follows from S_i without touching pixels again.
  const std::vector<std::array<double, 9>>& sh_integrals() const { return sh_integrals_; }

  // The streaming pass: sum of weight * radiance per cell (seen part only, no scaling), and
  // the brightest sample (by G) for the sun search. radiance must match the model's imager.
  struct Peak {
    float value = 0;
    int x = -1, y = -1;
    bool clipped = false;  // clipped in every exposure: its value is only a lower bound
  };
  // horizontal_seen (optional): per cell, the sum of weight * cos(zenith) * luminance, i.e. the
  // seen part's exact contribution to the horizontal illuminance.
  void accumulate(const ImageF& radiance, std::vector<Eigen::Vector3d>* S_rgb_seen, Peak* peak,
                  std::vector<double>* horizontal_seen = nullptr) const;
  // The same pass over a raw bracket, merging each sample on the fly (see measure_sky_bracket).
  void accumulate_bracket(const std::vector<BracketFrame>& frames, const RadiometricModel& radiometry,
                          const MergeOptions& merge, int threads, std::vector<Eigen::Vector3d>* S_rgb_seen,
                          Peak* peak, std::vector<double>* horizontal_seen = nullptr,
                          BracketWorkspace* workspace = nullptr, std::size_t* samples_merged = nullptr,
                          std::size_t* samples_clipped = nullptr, bool block_sums = false) const;
  // The cells and weights of the sample at (x, y), if (x, y) is a sample pixel that sees sky.
  // Block tables: every pixel of a sample block is a sample pixel, with the block's entries
  // times 1 / (s x s), its share of the block's mean.
  void sample_entries(int x, int y, std::vector<std::pair<int, float>>* out) const;
  bool is_sample(int x, int y) const;
  // Block tables (Sampling::Blocks at stride > 1): samples are blocks, numbered y * blocks_x + x.
  bool block_sampling() const { return blocks_; }
  int blocks_x() const { return block_w_; }
  int blocks_y() const { return block_h_; }
  // Per block row: the blocks [first, second) that hold every sample of that row (empty if none).
  const std::vector<std::pair<int, int>>& block_row_spans() const { return block_spans_; }
  // ENU unit ray at image position (x, y), from the table's ray grid (bilinear between exactly
  // unprojected rays at most 0.3 deg apart); NaN outside the lens's valid region.
  Eigen::Vector3d ray_enu(double x, double y) const;
  // Signed angle (rad) of an ENU direction above the sky mask (horizon, min elevation, skyline).
  double above_sky_mask_rad(const Eigen::Vector3d& d) const;

 private:
  SkyTable(const calib::CameraModel& model, const Dome& dome) : model_(model), dome_(dome) {}
  calib::CameraModel model_;
  int width_ = 0, height_ = 0;       // of the table's image
  double scale_ = 1, offset_ = 0;    // imager px = scale * table px + offset
  Dome dome_;
  Eigen::Matrix3d R_enu_cam_;
  SkyTableOptions options_;
  SkyTableStats stats_;
  bool blocks_ = false;
  int block_w_ = 0, block_h_ = 0;
  std::vector<std::pair<int, int>> block_spans_;
  // The per-frame reduction into S and H of RGB values at the samples (point tables: the imager's
  // image; block tables: block means, blocks_x wide), and the brightest sample (by G).
  void reduce(const float* image, std::vector<Eigen::Vector3d>* S, std::vector<double>* H, std::uint32_t* best_pixel,
              float* best_value) const;
  void accumulate_bracket_every_pixel(const std::vector<BracketFrame>& frames, const RadiometricModel& radiometry,
                                      const MergeOptions& merge, int threads, std::vector<Eigen::Vector3d>* S_rgb_seen,
                                      Peak* peak, std::vector<double>* horizontal, BracketWorkspace& workspace,
                                      std::size_t* samples_merged, std::size_t* samples_clipped) const;
  std::size_t point_sample_pixels(std::vector<std::uint32_t>& pixels) const;  // returns the runs' count
  void accumulate_bracket_blocks(const std::vector<BracketFrame>& frames, const RadiometricModel& radiometry,
                                 const MergeOptions& merge, int threads, std::vector<Eigen::Vector3d>* S_rgb_seen,
                                 Peak* peak, std::vector<double>* horizontal, BracketWorkspace& workspace,
                                 std::size_t* samples_merged, std::size_t* samples_clipped) const;
  // Point tables at stride > 1 and Bayer tables: the samples gathered, merged as a compact
  // bracket, reduced (footprint means with block_sums).
  void accumulate_bracket_points(const std::vector<BracketFrame>& frames, const RadiometricModel& radiometry,
                                 const MergeOptions& merge, int threads, std::vector<Eigen::Vector3d>* S_rgb_seen,
                                 Peak* peak, std::vector<double>* horizontal, BracketWorkspace& workspace,
                                 std::size_t* samples_merged, std::size_t* samples_clipped, bool block_sums) const;
  struct Run {
    std::uint32_t pixel;   // index of the first sample pixel in the image (y * W + x); block tables: of the block
    std::uint32_t weight;  // index of its weight in weights_
    std::uint32_t count;   // samples in the run (stride apart)
    std::uint32_t cell;
  };
  std::vector<Run> runs_;
  std::vector<float> weights_;    // sr per interior sample, in run order
  std::vector<float> weights_z_;  // the same times cos(zenith) of the sample
  struct Split {
    std::uint32_t pixel;
    std::uint32_t cell;
    float weight_sr;
    float weight_z;  // weight_sr times the mean cos(zenith) of the sample's piece in this cell
  };
  std::vector<Split> splits_;  // boundary samples, sorted by pixel
  std::vector<std::int32_t> sample_cell_;  // per sample pixel: cell, -1 not sky, -2 split
  std::vector<float> sample_weight_;       // per sample pixel: sr (interior samples)
  std::vector<double> seen_sr_;
  std::vector<std::array<double, 9>> sh_integrals_;
  class RayGrid;                         // sky_cells.cpp
  std::shared_ptr<const RayGrid> rays_;  // shared: tables are copied by value
};

struct SunMeasureOptions {
  double detect_ratio = 200;      // the peak must exceed the mean sky radiance this many times,
  double detect_ratio_clipped = 10;  // or this many when it is clipped in every exposure
  double margin_deg = 0.25;       // exclusion radius = disc (or clipped blob) radius + margin
  double annulus_factor = 2;      // the fill is fitted on [r, annulus_factor * r]
  double sun_radius_deg = 0.2666;
  // The disc (or clipped blob, blooming included) is searched no farther than this from the
  // peak: a bright patch larger than this is not the sun.
  double max_blob_radius_deg = 5;
};

struct SunEstimate {
  bool visible = false;
  Eigen::Vector3d dir_enu{0, 0, 1};
  Eigen::Vector2d centroid_px{0, 0};
  double illuminance_lux = 0;     // normal illuminance of the disc (measured or estimated)
  bool clipped = false;           // some disc pixel was clipped in every exposure
  bool estimated = false;         // illuminance from a clear-sky model, not measured
  double exclusion_radius_deg = 0;
  std::size_t pixels = 0;         // image pixels taken out as sun
  double filled_sr = 0;           // solid angle of sky filled in behind the sun
};

struct SkyMeasurement {
  std::vector<Eigen::Vector3d> S_rgb;  // per cell, scaled to the whole cell by 1 / coverage
  std::vector<double> S;               // luminance of S_rgb
  std::vector<double> coverage;        // seen fraction of each cell
  SunEstimate sun;
  // Of the sky without the sun, RGB, real SH (l <= 2). Zero until measured: Eigen leaves a
  // default-constructed vector uninitialised, and a measurement built by hand read garbage.
  std::array<Eigen::Vector3d, 9> sh9 = [] {
    std::array<Eigen::Vector3d, 9> zero;
    zero.fill(Eigen::Vector3d::Zero());
    return zero;
  }();
  double horizontal_illuminance_sky_lux = 0;
  double horizontal_illuminance_lux = 0;  // + sun
  double reduce_ms = 0, sun_ms = 0;
  // Sky samples merged (measure_sky_bracket) and of them those clipped in every exposure: their
  // radiance is only a lower bound (the shortest exposure's saturation).
  std::size_t samples = 0, samples_clipped = 0;
  // Legal but suspicious: "every exposure is saturated at 100.0 % of the sky pixels ...".
  std::vector<std::string> warnings;
};

// Above this fraction of the sky samples clipped in every exposure, measure_sky_bracket warns:
// the sun's disc and blooming stay far below it (a 5 deg blob is 0.4 % of the hemisphere).
inline constexpr double kSaturatedSkyWarnFraction = 0.01;

// clipped (optional, one byte per pixel, from merge_bracket) says where the radiance is only a
// lower bound. Never returns NaN: non-finite radiance, and results that overflow to non-finite
// values (S_i, SH9, illuminances), are refused with InvalidArgument.
SkyMeasurement measure_sky(const SkyTable& table, const ImageF& radiance,
                           const std::vector<std::uint8_t>* clipped = nullptr,
                           const SunMeasureOptions& options = {});

// Buffers the per-frame path reuses from frame to frame (allocating and faulting in fresh ones
// costs more than the merge). Keep one per stream; not shared between threads.
struct BracketWorkspace {
  std::vector<std::uint32_t> pixels;
  std::vector<std::vector<BracketFrame>> compact;  // per part
  std::vector<MergeResult> merged;                 // per part
  std::vector<std::vector<std::uint32_t>> block_sums;  // per part: vertical sums of a block row
  std::vector<std::vector<std::uint16_t>> block_max;   // per part: the same rows' maxima
  // Block tables, after accumulate_bracket: the merged block means (RGB, blocks_x x blocks_y)
  // and whether each is clipped in every exposure; the sun's window replaces those it covers.
  std::vector<float> block_values;
  std::vector<const float*> block_rows;  // each block row's merged means, in its thread's part
  std::vector<std::uint8_t> block_clipped;
  BracketTimings timings;
};

struct BracketMeasureOptions {
  SunMeasureOptions sun;
  MergeOptions merge;
  int threads = 1;             // for the streaming merge-and-reduce pass
  double sun_window_deg = 8;   // half-size of the fully merged window around the sun
  // At stride > 1 (RGB/mono tables; Bayer tables keep point samples): each sample takes the mean
  // DN of its whole footprint (stride x stride pixels, the half pixels on its edges shared with
  // the neighbours, so every pixel's light counts once) per exposure and channel before the
  // merge, instead of one pixel; a footprint with any pixel at the merge's saturation cut counts
  // as clipped in that exposure. Exact for a linear response (no inverse_response table); with a
  // table the mean is taken before linearising (a second-order bias inside one footprint).
  bool block_sums = false;
};

// The per-frame path from a raw bracket: merges only what S_i needs. The table's sample pixels
// are gathered into a compact bracket and merged by merge_bracket (the same per-pixel merge as
// on a whole frame, threads over parts), then reduced; a window around the sun is merged in
// full for the sun's measurement.
// Throws InvalidArgument (empty bracket, sizes that differ from the table's imager, a result that
// is not finite: a radiometric model whose scale overflows). Warns (SkyMeasurement::warnings) when
// more than kSaturatedSkyWarnFraction of the sky samples are clipped in every exposure.
SkyMeasurement measure_sky_bracket(const SkyTable& table, const std::vector<BracketFrame>& frames,
                                   const RadiometricModel& radiometry, const BracketMeasureOptions& options = {},
                                   BracketWorkspace* workspace = nullptr);

// 2x2 superpixels of raw Bayer frames (1 channel, the imager's size), every channel at the quad's
// centre, in DN with the black level kept, for superpixels [x0, x1) x [y0, y1) (x1, y1 <= 0: to
// the end). G is the mean of the quad's two G (rounded down on even and up on odd superpixels,
// unbiased over any area); R and B are bilinear over their four nearest (9:3:3:1), so that a
// gradient does not shift them half a pixel against G. A value that mixes in a pixel at or above
// clip_dn is that pixel's value (the merge then sees it clipped). Throws InvalidArgument (not 1
// channel, region outside, Cfa::None).
std::vector<BracketFrame> bin_bayer(const std::vector<BracketFrame>& raw, Cfa cfa, int x0 = 0, int y0 = 0,
                                    int x1 = 0, int y1 = 0, double clip_dn = 65535);
// The vignetting, and the whole radiometric model, in superpixel coordinates (centre, radius).
Vignetting binned_vignetting(const Vignetting& vignetting);
RadiometricModel binned_radiometry(const RadiometricModel& radiometry);

// Clear-sky direct normal illuminance (lux) at a sun elevation, for a sun clipped in every
// exposure: Meinel's transmittance with Kasten & Young's air mass, 93 lm/W. A flagged estimate.
double clear_sky_direct_normal_lux(double sun_elevation_deg);

}  // namespace skyshade::luminance
