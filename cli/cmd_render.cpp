// skyshade render: scene + basis + sky + HMD camera pose + frame -> the composited frame (PNG).
// docs/RUNTIME.md "Compositor".
#include <chrono>
#include <optional>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <filesystem>
#include <sstream>

#include <Eigen/Geometry>

#include "args.hpp"
#include "skyshade/base/read_file.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/calib/camera_model.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/sky.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/compositor.hpp"
#include "skyshade/runtime/ray_caster.hpp"
#include "skyshade/runtime/recombine.hpp"
#include "skyshade/runtime/scene.hpp"
#include "skyshade/runtime/shading.hpp"

namespace skyshade::cli {

namespace {

// 16 numbers, row-major, from "a,b,c,..." or a file holding them (JSON array or whitespace).
Eigen::Matrix4d parse_matrix(const std::string& text_or_path, const std::string& what) {
  // A path when such a file exists (a directory or FIFO is refused), else the numbers themselves.
  std::error_code ec;
  std::string text = std::filesystem::exists(text_or_path, ec)
                               ? read_regular_file(text_or_path, 1u << 20, what + " file")
                               : text_or_path;
  for (char& ch : text)
    if (ch == '[' || ch == ']' || ch == ',' || ch == '\n' || ch == '\t') ch = ' ';
  std::istringstream in(text);
  std::vector<double> v;
  for (std::string tok; in >> tok;) v.push_back(parse_number(tok, what));
  if (v.size() != 16) throw UsageError(what + ": needs 16 numbers (4x4 row-major), got " + std::to_string(v.size()));
  Eigen::Matrix4d T;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) T(r, c) = v[static_cast<std::size_t>(4 * r + c)];
  return T;
}

Eigen::Matrix4d pose_from_json(const std::string& path) {
  const std::string text = read_regular_file(path, 1u << 20, "pose file");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw ParseError(path + ": not JSON: " + e.what());
  }
  const auto mat = [&](const nlohmann::json& a) {
    if (!a.is_array() || a.size() != 16) throw ParseError(path + ": a 4x4 pose must be 16 numbers, row-major");
    Eigen::Matrix4d T;
    for (int k = 0; k < 16; ++k) T(k / 4, k % 4) = a[static_cast<std::size_t>(k)].get<double>();
    return T;
  };
  try {
    if (j.contains("T_cam_enu")) return mat(j["T_cam_enu"]);
    if (j.contains("T_enu_cam")) return mat(j["T_enu_cam"]).inverse();
    if (j.contains("rt_cam_enu")) {
      const auto& a = j["rt_cam_enu"];
      if (!a.is_array() || a.size() != 6) throw ParseError(path + ": rt_cam_enu must be 6 numbers");
      return runtime::matrix_from_rt({a[0].get<double>(), a[1].get<double>(), a[2].get<double>()},
                                     {a[3].get<double>(), a[4].get<double>(), a[5].get<double>()});
    }
  } catch (const nlohmann::json::exception& e) {
    throw ParseError(path + ": " + e.what());
  }
  throw ParseError(path + ": no T_cam_enu, T_enu_cam or rt_cam_enu");
}

}  // namespace

int run_render(const Argv& argv) {
  const Args args(argv,
                  {"scene", "basis", "sky", "camera", "hmd-model", "T-cam-enu", "T-enu-hmd", "pose", "background",
                   "out", "shading", "albedo", "white-lux", "threads", "supersample"},
                  {"json", "no-shadows", "no-sun"});
  if (!args.positionals().empty()) throw UsageError("unexpected argument '" + args.positionals()[0] + "'");
  using Clock = std::chrono::steady_clock;
  const auto ms_since = [](Clock::time_point t) {
    return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
  };
  const auto t_start = Clock::now();
  const std::string camera_path = args.value("camera") ? *args.value("camera") : args.required("hmd-model");
  Eigen::Matrix4d T_cam_enu;
  const int poses = (args.value("T-cam-enu") ? 1 : 0) + (args.value("T-enu-hmd") ? 1 : 0) + (args.value("pose") ? 1 : 0);
  if (poses != 1) throw UsageError("give exactly one of --T-cam-enu, --T-enu-hmd, --pose");
  if (const auto v = args.value("T-cam-enu")) T_cam_enu = parse_matrix(*v, "--T-cam-enu");
  if (const auto v = args.value("T-enu-hmd")) T_cam_enu = parse_matrix(*v, "--T-enu-hmd").inverse();
  if (const auto v = args.value("pose")) T_cam_enu = pose_from_json(*v);
  const double albedo = args.number_or("albedo", 0.6, Range::between(0, 1));
  // Every number checked before seconds of loading and baking (a bad --white-lux was found last).
  const double white_lux = args.value("white-lux") ? args.number("white-lux", Range::positive()) : 0;  // 0: not given
  const int threads = args.threads_or("threads", 0);
  runtime::ShadingOptions so;
  if (const auto v = args.value("shading")) so.method = runtime::shading_method_from_string(*v);
  so.sun_shadows = !args.flag("no-shadows");

  const auto t_open = Clock::now();
  const runtime::Scene scene = runtime::read_scene(args.required("scene"));
  const runtime::BasisStore store = runtime::BasisStore::open(args.required("basis"));
  const luminance::Sky sky = luminance::read_sky_json(args.required("sky"));
  const calib::CameraModel hmd = calib::CameraModel::load(camera_path);
  const std::string bg_path = args.required("background");
  const cv::Mat bgr = cv::imread(bg_path, cv::IMREAD_COLOR);
  if (bgr.empty()) throw IoError("cannot read background image '" + bg_path + "'");
  if (bgr.cols != hmd.width_px() || bgr.rows != hmd.height_px())
    throw InvalidArgument("background '" + bg_path + "' is " + std::to_string(bgr.cols) + "x" + std::to_string(bgr.rows) +
                          ", the camera model's imager is " + std::to_string(hmd.width_px()) + "x" +
                          std::to_string(hmd.height_px()));
  runtime::RgbImage bg;
  {
    cv::Mat rgb;
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
    bg.width = rgb.cols, bg.height = rgb.rows;
    bg.rgb.assign(rgb.data, rgb.data + rgb.total() * 3);
  }
  const double ms_open = ms_since(t_open);

  // Recombination: alpha per plane (the sun exact).
  runtime::RecombineOptions ro;
  ro.threads = threads;
  ro.sun = !args.flag("no-sun");
  ro.packed_layout = false;  // one frame: the packed copy pays off only over many
  runtime::Recombiner rec(store, ro);
  const std::vector<runtime::PlaneImage>& alpha = rec.run(runtime::SkyFrame::of(sky));
  const double ms_recombine = rec.stats().ms_total;

  // Shading: irradiance per corner, then a display value albedo * E / white per channel.
  const auto t_shade = Clock::now();
  runtime::SkyLighting light = runtime::SkyLighting::from(sky);
  if (args.flag("no-sun")) light.sun_visible = false, light.sun_rgb_lux.setZero();
  const runtime::Mesh model_enu = scene.model_enu();
  const runtime::RayCaster caster(model_enu);
  const runtime::Shader shader(light, so);
  const runtime::ShadedMesh shaded = runtime::shade_mesh(model_enu, shader, &caster);
  // White: the illuminance on a horizontal surface under the whole sky and sun, unless given.
  // Given, it must be > 0 (0 drew the model black); the default is 0 only under a black sky.
  const double white = white_lux > 0 ? white_lux : shader.irradiance({0, 0, 1}).maxCoeff();
  // Each triangle's own albedo (a glTF material's base colour), --albedo where it has none.
  const std::vector<Eigen::Vector3f> colour = runtime::display_colours(shaded, model_enu, albedo, white);
  const double ms_shade = ms_since(t_shade);

  const auto t_setup = Clock::now();
  runtime::CompositorOptions co;
  co.supersample = args.number_or("supersample", co.supersample, Range::between(0.25, 8));
  runtime::Compositor comp(hmd, co);
  comp.set_model(shaded.positions);
  std::vector<runtime::ShadowPlane> planes;
  for (std::size_t j = 0; j < store.planes(); ++j) planes.push_back(store.plane(j).plane);
  comp.set_planes(planes);
  const double ms_setup = ms_since(t_setup);
  comp.set_model_colours(colour);
  for (std::size_t j = 0; j < alpha.size(); ++j) comp.set_plane_alpha(j, alpha[j]);
  runtime::CompositorTimings ct;
  const runtime::RgbImage out = comp.render(T_cam_enu, bg, &ct);

  const std::string out_path = args.required("out");
  const auto t_write = Clock::now();
  {
    const cv::Mat rgb(out.height, out.width, CV_8UC3, const_cast<std::uint8_t*>(out.rgb.data()));
    cv::Mat o;
    cv::cvtColor(rgb, o, cv::COLOR_RGB2BGR);
    bool ok = false;
    try {
      ok = cv::imwrite(out_path, o);
    } catch (const cv::Exception& e) {
      throw IoError("cannot write '" + out_path + "': " + e.what());
    }
    if (!ok) throw IoError("cannot write '" + out_path + "' (OpenCV imwrite failed)");
  }
  const double ms_write = ms_since(t_write);

  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["out"] = out_path;
    j["renderer"] = comp.gl_renderer();
    j["image"] = {out.width, out.height};
    const runtime::PinholeCamera& p = comp.pinhole();
    j["pinhole"] = {{"width_px", p.width_px}, {"height_px", p.height_px}, {"f_px", p.f_px},
                    {"pixels_outside", comp.pixels_outside_pinhole()}};
    j["shading"] = {{"method", runtime::to_string(so.method)}, {"sun_shadows", so.sun_shadows},
                    {"triangles", model_enu.triangles.size()}, {"sun_rays", shaded.stats.sun_rays},
                    {"sun_shadowed", shaded.stats.sun_shadowed}, {"degenerate", shaded.stats.degenerate},
                    {"white_lux", white}, {"albedo", albedo}, {"albedo_from_model", model_enu.has_albedo()},
                    {"sh9_from_json", !sky.sh9_projected}};
    j["planes"] = planes.size();
    j["sun"] = {{"visible", light.sun_visible}, {"rays_planes", rec.stats().sun_rays}};
    j["timings_ms"] = {{"open", ms_open},           {"recombine", ms_recombine}, {"shade", ms_shade},
                       {"setup", ms_setup},         {"upload", ct.ms_upload},    {"draw", ct.ms_draw},
                       {"warp", ct.ms_warp},        {"readback", ct.ms_readback}, {"write", ms_write},
                       {"total", ms_since(t_start)}};
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("rendered %dx%d on %s: recombine %.2f ms, shade %.2f ms, upload %.2f, draw %.2f, warp %.2f, readback %.2f\n",
              out.width, out.height, comp.gl_renderer().c_str(), ms_recombine, ms_shade, ct.ms_upload, ct.ms_draw,
              ct.ms_warp, ct.ms_readback);
  std::printf("wrote %s\n", out_path.c_str());
  return 0;
}

}  // namespace skyshade::cli
