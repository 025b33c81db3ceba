// skyshade: one executable, git-style subcommands. The only place that picks exit codes.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <iostream>
#include <string>

#include <glog/logging.h>

#include "args.hpp"
#include "commands.hpp"
#include "limit_options.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {
namespace {

int run_help(const Argv& args);

const Command kHelp = {"help", "list the subcommands, or show one's usage", "skyshade help [COMMAND]",
                       run_help};

int run_help(const Argv& args) {
  if (!args.empty()) {
    for (const auto& c : commands()) {
      if (args[0] == c.name) {
        std::cout << "usage: " << c.usage << "\n\n" << c.summary << "\n";
        return 0;
      }
    }
    throw UsageError("no such command '" + args[0] + "'");
  }
  std::cout << "usage: skyshade COMMAND [ARGS]\n\n"
               "Shading and shadowing of virtual architecture under the real sky.\n\ncommands:\n";
  for (const auto& c : commands()) std::printf("  %-10s %s\n", c.name, c.summary);
  std::cout << "\n'skyshade help COMMAND' shows a command's usage.\n\n" << kLimitOptionsHelp;
  return 0;
}

// Help, models, the sun, the dome, the site, skies, luminance, bake and relight.
std::vector<Command> general_commands() {
  return {
      kHelp,
      {"model", "camera models: info, project, unproject, copy (mrcal .cameramodel)",
       "skyshade model info FILE [--json]\n"
       "       skyshade model project FILE [--status]    < 'x y z' lines > 'u v' lines\n"
       "       skyshade model unproject FILE [--status]  < 'u v' lines > 'x y z' unit vectors\n"
       "       skyshade model copy FILE OUT   (full precision, without optimization_inputs)\n"
       "Lines that are empty or start with '#' are skipped. 'nan nan' (or 'nan nan nan') marks a\n"
       "point without a value; --status adds a column saying why (ok, outside_imager,\n"
       "behind_camera, outside_knots, not_finite, failed).",
       run_model},
      {"sun", "the sun's position (NREL SPA) at a place and time",
       "skyshade sun --lat DEG --lon DEG --height M --time ISO8601 [--delta-t S]\n"
       "             [--pressure MBAR] [--temperature C] [--refraction DEG] [--slope DEG]\n"
       "             [--azimuth-rotation DEG] [--json]\n"
       "ISO8601 needs an offset, e.g. 2003-10-17T12:30:30-07:00 or ...Z. Height is ellipsoidal.\n"
       "Without --delta-t, Delta-T is estimated (Espenak & Meeus).",
       run_sun},
      {"dome", "the dome of sky cells (geodesic, or Radiance's Tregenza/Reinhart patches)",
       "skyshade dome geodesic:F|tregenza|reinhart:MF [--json] [--polygons] [--svg FILE]\n"
       "F in [1, 32], MF in [1, 16] (reinhart:1 = tregenza, 145 patches; Radiance's ground patch is\n"
       "not a cell). --json prints one object with 'cells' (dir_enu, solid_angle_sr, ...).",
       run_dome},
      {"site", "WGS84 <-> local ENU about a site origin (GeographicLib)",
       "skyshade site to-enu --origin LAT,LON,H [--orthometric] [--json]     < 'lat lon h' lines\n"
       "       skyshade site to-geodetic --origin LAT,LON,H [--orthometric] [--json] < 'e n u' lines\n"
       "Heights are WGS84-ellipsoidal; --orthometric needs a GeographicLib geoid dataset.",
       run_site},
      {"radiometry", "the sky camera's radiometric model: calibrate from a bracket, inspect",
       "skyshade radiometry calibrate --bracket BRACKET.csv [--black-level N] [--saturation N] [--linear]\n"
       "             [--knots N] [--lambda L] [--read-noise DN] [--gain-e-per-dn G] [--nd T]\n"
       "             [--reference-luminance CD_M2 --reference-pixel U,V] --out RADIOMETRY.json [--json]\n"
       "Field fits, each updating --radiometry IN into --out OUT, residuals in text or --json:\n"
       "skyshade radiometry calibrate --radiometry IN --out OUT --flat-field DIR|A.csv,B.csv,..\n"
       "             [--vignetting-centre X,Y] [--vignetting-radius PX] [--vignetting-terms N (3)] [--min-frames N (3)]\n"
       "             [--max-nonuniformity F (0.01)] [--one-falloff]    vignetting from a sphere or overcast headings\n"
       "             (colour views: each channel's falloff is stored; --one-falloff keeps the channels' mean only)\n"
       "skyshade radiometry calibrate --radiometry IN --out OUT --chart CHART.json --bracket CHART.csv\n"
       "             [--white-balance] [--patch-inset F (0.25)]          colour matrix from a reflectance chart\n"
       "skyshade radiometry calibrate --radiometry IN --out OUT --nd-with A.csv --nd-without B.csv\n"
       "             [--max-spread F (0.1)]                              ND transmission per channel\n"
       "skyshade radiometry calibrate --radiometry IN --out OUT --luxmeter LUX --bracket SKY.csv\n"
       "             --model SKY.cameramodel --R-enu-cam r00,...,r22 [--dome geodesic:6] [--luxmeter-max-factor F (3; 0 = off)]\n"
       "             [--threads N]                                       absolute scale from horizontal illuminance\n"
       "skyshade radiometry merge --bracket BRACKET.csv [--radiometry FILE | --black-level N --saturation N]\n"
       "             --out RADIANCE.exr [--json]",
       run_radiometry},
      {"sky", "simulate sky brackets with exact truth (15 CIE skies, sun, obstructions)",
       "skyshade sky simulate --model SKY.cameramodel [--R-enu-cam r00,...,r22] [--cie-type N]\n"
       "             [--sun-azimuth-deg A --sun-elevation-deg E | --lat --lon --time ISO8601] [--exposures-us A,B,C]\n"
       "             [--scale CD_M2_PER_DN_S] [--zenith-luminance L] [--sun-illuminance E] [--horizon-deg E1,...]\n"
       "             [--bit-depth N] [--noise none|realistic|low-light|FULLWELL_E,READ_E,DARK_E_PER_S | --no-noise]\n"
       "             [--seed N] [--bayer] [--dome geodesic:F]\n"
       "             --out DIR   (writes frames, bracket.csv, radiometry.json, truth.json)\n"
       "       skyshade sky record --model SKY.cameramodel --lat DEG --lon DEG --time ISO8601 [--interval-s S]\n"
       "             [--sun-time-scale K] [--brackets N] [--cie-types 12,7,1] [--repeat-every N] [--exposures-us A,B,C] [--scale S]\n"
       "             [--R-enu-cam ...] [--dome geodesic:F] [--seed N]\n"
       "             [--noise none|realistic|low-light|FULLWELL_E,READ_E,DARK_E_PER_S | --no-noise] --out DIR\n"
       "             (a time-lapse of raw RGGB brackets as a capture recording, truth.jsonl beside it)\n"
       "       skyshade sky target --out DIR [--size W,H (640,480)] [--views N (4)] [--gradient GX,GY (per px)]\n"
       "             [--vignetting A1,A2,..] [--vignetting-r A1,.. --vignetting-g A1,.. --vignetting-b A1,..]\n"
       "             [--camera-to-rgb m00,...,m22] [--nd T] [--nd-colour R,G,B] [--noise ..] [--seed N]\n"
       "             (calibration targets with truth: flat-field views, a ColorChecker, a scene with and without ND)",
       run_sky},
      {"luminance", "sky bracket -> S_i per dome cell, the sun, SH9",
       "skyshade luminance --model SKY.cameramodel --R-enu-cam r00,r01,r02,r10,r11,r12,r20,r21,r22\n"
       "             --bracket BRACKET.csv [--radiometry FILE | --black-level N --saturation N]\n"
       "             --dome geodesic:F|tregenza|reinhart:MF --json OUT.json [--svg S.svg] [--truth TRUTH.json]\n"
       "             [--stride N|auto] [--sampling blocks|points] [--footprint-means]   (blocks: every pixel's light)\n"
       "             [--threads N] [--min-elevation-deg E] [--skyline-deg E1,E2,...]\n"
       "             [--lat DEG --lon DEG [--height M] --time ISO8601]   (adds sun.spa: SPA's direction and\n"
       "             its angle to the measured sun) [--cfa none|RGGB|GRBG|GBRG|BGGR] (raw mosaics; default:\n"
       "             the radiometric model's cfa)\n"
       "             [--radiance-skyvec OUT.skyvec [--radiance-sun SUN.rad | --radiance-sun-in-patches]\n"
       "              [--ground-reflectance R | --ground-radiance R,G,B]]   (a Radiance sky vector for\n"
       "             dctimestep, --dome tregenza or reinhart:MF; --json then optional; docs/LUMINANCE.md)",
       run_luminance},
      {"bake", "scene + dome -> basis store: per plane and dome cell, the model's shadow (Embree)",
       "skyshade bake --scene SCENE.json --dome geodesic:F|tregenza|reinhart:MF --out BASIS [--samples N]\n"
       "              [--quantisation u8|u16|fp16|f32] [--tile N] [--threads N] [--seed N] [--json] [--quiet]\n"
       "SCENE.json: docs/RUNTIME.md; its model: .gltf/.glb (glTF 2.0), .obj or procedural:pagoda.\n"
       "A progress bar goes to stderr unless --quiet.",
       run_bake},
      {"relight", "basis store + sky (luminance JSON or Radiance sky vector) -> alpha per shadowing plane (EXR)",
       "skyshade relight --basis BASIS (--sky SKY.json | --radiance-skyvec SKY.skyvec) --out DIR\n"
       "                 [--threads N] [--negligible REL]\n"
       "                 [--kernel automatic|scalar|avx2|avx512] [--sun-edge-samples N]\n"
       "                 [--no-sun] [--planes NAME,NAME] [--json]\n"
       "Writes DIR/<plane>.exr: float RGB alpha (fraction of sky + sun light the model removes),\n"
       "rows along v, columns along u. The sky must be on the basis's dome.",
       run_relight},
  };
}

// Boards, detection and the calibration solve.
std::vector<Command> calibration_commands() {
  return {
      // @anchor commands-detect (boards, detect)
      {"board", "a calibration board: print-ready SVG (exact mm scale), PNG, definition JSON",
       "skyshade board [--layout aprilgrid|charuco|chessboard] [--cols N --rows N] --out DIR [--json]\n"
       "               aprilgrid: [--tag-size-mm S (30)] [--gap-mm G (= S)] [--family tag36h11] [--first-id N]\n"
       "               charuco/chessboard: [--square-mm Q (40)] [--marker-mm M (30)] (charuco rows odd)\n"
       "               [--margin-mm M (10)] [--dpi D (300)]\n"
       "skyshade board --kalibr target.yaml --out DIR        a Kalibr aprilgrid/checkerboard as printed\n"
       "Board file, lattice order and pixel convention: docs/DETECTION.md.",
       run_board},
      {"detect", "AprilTags in an image, or a board in many images -> mrcal corners.vnl",
       "skyshade detect --tags tag36h11 IMAGE [--json] [--refine edgefit|none|cornersubpix|apriltag-edges]\n"
       "skyshade detect --board BOARD.json --images 'GLOB' --out corners.vnl [--threads N] [--refine R]\n"
       "                [--json] [--quiet]\n"
       "Both: [--max-image-pixels N] refuses larger images before decoding (default 100000000).\n"
       "Corners: (0,0) = centre of the top-left pixel; AprilTag's corner order. corners.vnl has the\n"
       "'# filename x y weight' legend (mrcal-calibrate-cameras --corners-cache-has-weights).",
       run_detect},
      // @anchor commands-solve (calibrate)
      {"calibrate", "mrcal intrinsic calibration from corners.vnl or images + board; report and verdict",
       "skyshade calibrate --corners FILE.vnl --imagersize W H --object-spacing M --object-width-n N\n"
       "             [--object-height-n M] [--corners-cache-has-weights] --lensmodel LENSMODEL_...\n"
       "             [--focal PX | --fov DEG] --out MODEL.cameramodel [--report DIR] [--json]\n"
       "       skyshade calibrate --images 'GLOB' --board BOARD.json --lensmodel LENSMODEL_... --out MODEL\n"
       "             [--threads N] [--report DIR] [--json]\n"
       "Options: --max-rms PX (quality gate, default 2), --no-outlier-rejection, --no-warp, --no-uncertainty,\n"
       "--uncertainty-range M (0 = infinity), --observed-pixel-uncertainty PX, --accept-bad (write a model\n"
       "that failed the gate), --quiet, --verbose-solver, --solver skyshade|mrcal (who solves the final stage:\n"
       "skyshade's own LM over mrcal's cost, the default, or mrcal_optimize), --cross-validate (solve two\n"
       "alternating halves of the views alone, write MODEL.half1/.half2.cameramodel, report their projection\n"
       "difference as mrcal's projection_diff computes it). The model carries mrcal's optimization_inputs:\n"
       "mrcal-show-projection-uncertainty, -show-residuals*, -show-projection-diff work on it.\n"
       "Exit 1 when the model fails the gate.",
       run_calibrate},
  };
}

// Cameras, capture, recordings and registration.
std::vector<Command> capture_commands() {
  return {
      // @anchor commands-capture-record (capture, recording)
      {"capture", "record any camera (aravis:, v4l2:, replay:) into a crash-safe recording",
       "skyshade capture --camera aravis:ID|v4l2:/dev/videoN|replay:DIR --out DIR [--frames N] [--duration S]\n"
       "                 [--exposures-us A,B,C [--settle-frames N|auto [--lag-probe-us E]]]\n"
       "                 [--pixel-format F] [--width W --height H] [--exposure-us E]\n"
       "                 [--realtime] [--speed X] [--durability full|kernel] [--min-free-mb N]\n"
       "                 [--png-compression 0..9] [--queue-frames N] [--json] [--quiet]\n"
       "Progress (fps, drops, saturation %) on stderr; Ctrl-C ends the recording cleanly.\n"
       "--settle-frames auto measures the camera's exposure lag from its images first (at E and 4E\n"
       "us, default the brackets' geometric mean; hold the camera still on a lit scene).\n"
       "v4l2-fake:[WxH[:lag=N]] is an in-memory UVC device for tests. Format: docs/CAPTURE.md.",
       run_capture},
      {"recording", "verify a recording: every indexed frame present and matching its checksum",
       "skyshade recording check DIR [--json] [--quiet]\n"
       "Counts per camera and status, sequence gaps, timestamp reversals; exit 1 on damage.",
       run_recording},
      // @anchor commands-capture-aravis (cameras)
      {"cameras", "list reachable Aravis (GigE Vision, USB3 Vision) and V4L2 cameras",
       "skyshade cameras [--json]\n"
       "Aravis devices answer GigE Vision discovery or sit on USB; V4L2 devices are /dev/video*\n"
       "capture nodes. Each line starts with the id 'skyshade capture --camera' takes.",
       run_cameras},
      // @anchor commands-register (register)
      {"register", "site registration: model placement, sky camera heading from the sun, HMD pose from tags",
       "skyshade register --site SITE.json [--sun-track TRACK.csv | --recording DIR [--radiometry FILE]\n"
       "                  [--sun-sigma-deg S (0.03)]] [--tags TAGS.json] --out REGISTRATION.json\n"
       "                  [--json] [--corner-sigma-px S] [--max-heading-sigma-deg D] [--min-track-span-deg D]\n"
       "                  [--delta-t S] [--svg RESIDUALS.svg]\n"
       "TRACK.csv: 'wall_time_iso8601,x_cam,y_cam,z_cam,sigma_deg' (sun directions in the sky camera)\n"
       "or 'wall_time_iso8601,u_px,v_px,sigma_px' (sun centroids, through the site's sky model).\n"
       "--recording: the sun found in each of the recording's sky brackets (role=sky or cam0) instead.\n"
       "TAGS.json: {\"detections\": [{\"id\": N, \"corners\": [[x, y] x 4]}]}. docs/REGISTRATION.md.\n"
       "Exit 1 when a requested part is refused (the file is still written, with the reasons).",
       run_register},
  };
}

// Rendering, replay, live sessions, session simulation and the demo.
std::vector<Command> render_and_session_commands() {
  return {
      // @anchor commands-render (render)
      {"render", "scene + basis + sky + HMD pose + frame -> the model shaded and its shadows composited (PNG)",
       "skyshade render --scene SCENE.json --basis BASIS --sky SKY.json --camera HMD.cameramodel\n"
       "                (--T-cam-enu 16,NUMBERS|FILE | --T-enu-hmd FILE | --pose POSE.json)\n"
       "                --background FRAME.png --out OUT.png [--shading sun+sh9|sh9|six-lsq|six-naive]\n"
       "                [--albedo A (0.6)] [--white-lux E] [--no-shadows] [--no-sun] [--supersample S]\n"
       "                [--threads N] [--json]\n"
       "--hmd-model is --camera. POSE.json: {\"T_cam_enu\": [16]} | {\"T_enu_cam\": [16]} | {\"rt_cam_enu\": [6]}.\n"
       "The model's colour is albedo * irradiance / white (default: the horizontal illuminance), sRGB;\n"
       "albedo: each triangle's own (a glTF material's base colour), --albedo where it has none.\n"
       "Needs EGL (surfaceless Mesa or a GPU driver); --json prints timings_ms per stage.",
       run_render},
      // @anchor commands-session (replay, live)
      {"replay", "a recorded session through the sky loop: brackets -> S_i and the sun -> alpha, with a report",
       "skyshade replay DIR (--sky-model SKY.cameramodel | --site SITE.json) --basis BASIS --out OUT\n"
       "                [--scene SCENE.json --site SITE.json [--hmd-camera camN] [--hmd-model FILE] [--poses FILE]\n"
       "                 [--albedo A] [--supersample S (1)] [--budget-ms MS (33)] [--no-frames]] [--no-skip]\n"
       "                [--R-enu-cam r00,...,r22] [--radiometry FILE (default DIR/radiometry.json)] [--camera cam0]\n"
       "                [--stride N|auto] [--threads N] [--unchanged REL] [--max-sky-age-s S] [--truth FILE] [--json]\n"
       "                [--sky-thread on|off (on)] [--latest-sky [--first-sky-wait-s S (0)]] [--sky-nice N (10)] [--pin-threads]\n"
       "                [--pose tracked|full-frame]\n"
       "The sky half runs on its own thread (--sky-thread off: on the HMD frames' path, as before); each HMD\n"
       "frame is composited on the sky of the brackets before it, waited for (deterministic: the same frames\n"
       "on every run), or with --latest-sky on whatever sky is published (live's default), never waited for:\n"
       "frames before the first sky pass through (--first-sky-wait-s: wait up to S once for it). The pose: the\n"
       "surveyed tags tracked frame to frame (a full-frame search when one is lost), or --pose full-frame.\n"
       "Writes OUT/frames.jsonl (per bracket: state measured|unchanged|held|stale|none, note, sun, ms),\n"
       "OUT/<plane>.exr (the last good sky's alpha), sky.svg, timing.svg and report.md; with --scene, per HMD\n"
       "frame (pose from the site's surveyed tags -> shading -> composite) OUT/frames/NNNNNN.png, hmd.jsonl,\n"
       "hmd_timing.svg and hmd_pose.svg.",
       run_replay},
      {"session", "simulate a whole site session with exact truth (the demo's recording)",
       "skyshade session simulate --model SKY.cameramodel --hmd-model HMD.cameramodel --lat DEG --lon DEG\n"
       "                 --time ISO8601 [--height M] [--interval-s S] [--sun-time-scale K] [--brackets N]\n"
       "                 [--cie-types A,B,..] [--repeat-every N] [--exposures-us A,B,..] [--dome geodesic:F]\n"
       "                 [--noise none|realistic|low-light|FW_E,READ_E,DARK_E_PER_S | --no-noise] [--hmd-frames N (per\n"
       "                 bracket, 3)] [--hmd-fps F (0: 0.5 s after each bracket)]\n"
       "                 [--hmd-render-every N (1: each frame its own view)] [--jpeg-quality Q (92)]\n"
       "                 [--hmd-supersample S (3)] [--tags-lost-every S --tags-lost-for S (the HMD looks away\n"
       "                 from every tag)] --out DIR [--json]\n"
       "Writes DIR/site.json, scene.json, wall.obj, sky.cameramodel, hmd.cameramodel and DIR/recording\n"
       "(cam0: raw sky brackets; cam1: the HMD's MJPEG frames) with truth.jsonl and hmd_truth.jsonl.",
       run_session},
      {"live", "the session loop on live cameras: sky brackets + HMD frames -> composited frames and a report",
       "skyshade live --sky aravis:ID|replay:DIR --hmd v4l2:/dev/videoN|replay:DIR --site SITE.json --scene SCENE.json\n"
       "              --basis BASIS --radiometry SKY-RADIOMETRY.json --out OUT [--exposures-us A,B,.. (2,40,800,16000,320000)]\n"
       "              [--settle-frames N|auto [--lag-probe-us E]] [--duration S] [--replay-speed X] [--deterministic]\n"
       "              [replay's loop options] [--json]\n"
       "Two capture threads (the sky's bracket controller, the HMD camera) feed the replay loop; the newest HMD\n"
       "frame is kept when processing falls behind (drops counted); a lost camera is reopened with backoff,\n"
       "the last sky held and flagged. Ctrl-C ends it cleanly. Writes what replay writes.",
       run_live},
      {"demo", "the main job on bundled data: sun track over the dome, seen by the sky camera",
       "skyshade demo [--model FILE] [--date YYYY-MM-DD] [--lat DEG --lon DEG --height M]\n"
       "              [--utc-offset HOURS] [--dome geodesic:F] [--step-min N] --out DIR [--json]",
       run_demo},
  };
}

}  // namespace

const std::vector<Command>& commands() {
  static const std::vector<Command> list = [] {
    std::vector<Command> all;
    for (auto group : {general_commands, calibration_commands, capture_commands, render_and_session_commands})
      for (Command& c : group()) all.push_back(c);
    return all;
  }();
  return list;
}

}  // namespace skyshade::cli

int main(int argc, char** argv) {
  using namespace skyshade::cli;
  // Ceres logs a failed solve through glog at ERROR level whatever its options say; every solve's
  // outcome is reported by skyshade itself (a status and a message), so glog stays quiet unless
  // asked for (GLOG_minloglevel=0 in the environment).
  if (!std::getenv("GLOG_minloglevel")) FLAGS_minloglevel = google::GLOG_FATAL;
  const std::string command = argc > 1 ? argv[1] : "help";
  Argv rest(argv + (argc > 1 ? 2 : 1), argv + argc);
  const Command* found = nullptr;
  for (const auto& c : commands())
    if (command == c.name) found = &c;
  if (command == "--help" || command == "-h") found = &commands()[0];
  if (command == "--version") {
    std::cout << "skyshade 0.1.0\n";
    return 0;
  }
  if (!found) {
    std::cerr << "skyshade: unknown command '" << command << "' (try 'skyshade help')\n";
    return 2;
  }
  // `skyshade COMMAND --help` (or -h) anywhere among its arguments: its usage, as `skyshade help COMMAND`.
  if (found != &commands()[0] && std::find_if(rest.begin(), rest.end(), [](const std::string& a) {
        return a == "--help" || a == "-h";
      }) != rest.end()) {
    return commands()[0].run({found->name});
  }
  try {
    set_resource_limits(take_limit_options(rest));
    return found->run(rest);
  } catch (const UsageError& e) {
    std::cerr << "skyshade " << found->name << ": " << e.what() << "\nusage: " << found->usage << "\n";
    return 2;
  } catch (const skyshade::LimitExceeded& e) {
    const std::string option = limit_option(e.limit());
    std::cerr << "skyshade " << found->name << ": error: " << e.what();
    if (!option.empty()) std::cerr << " (resource limit " << e.limit() << "; " << option << " raises it)";
    std::cerr << "\n";
    return 1;
  } catch (const skyshade::Error& e) {
    std::cerr << "skyshade " << found->name << ": error: " << e.what() << "\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "skyshade " << found->name << ": unexpected error: " << e.what() << "\n";
    return 70;
  }
}
