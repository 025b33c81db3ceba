// Tag corner refinement: its tail, its tags found and its time per frame, against raw AprilTag
// 3.3, for each refinement and decimation, on (a) tag lattice boards rendered through a
// 200-degree stereographic fisheye and a strongly distorted OPENCV8 lens with blur, photon and
// read noise, JPEG, vignetting and grazing views (tests/detect_imperfect.hpp), over several
// seeds; (b) AprilTag's real test images against their reference corners.
//   bench_refine [--seeds N] [--dump K] [--real DIR [--write-corners OUTDIR]] [--decimate1] [--pinhole]
// Each seed is one run over all 16 views: per-run statistics, then median [min, max] over runs.
// --dump K prints the K worst corners of every refinement with what raw AprilTag gave there.
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "../tests/apriltag_reference.hpp"
#include "../tests/detect_imperfect.hpp"
#include "bench_common.hpp"
#include "skyshade/calib/detect.hpp"

using namespace skyshade;
using namespace skyshade::calib;

namespace {

struct Method {
  std::string name;
  CornerRefine refine;
  double decimate;
  int edge_degree = 2;
};

bool g_decimate1_only = false;
bool g_pinhole = false;  // --pinhole: 8 views through a pinhole lens (800x600, f 800) instead
std::string g_corners_dir;  // --write-corners DIR: each method's corners on the real images  // --decimate1: skip the decimate 2 rows (quicker)

std::vector<Method> methods() {
  std::vector<Method> m = {{"raw AprilTag 3.3, decimate 1", CornerRefine::kNone, 1},
                           {"edge fit, decimate 1", CornerRefine::kEdgeFit, 1},
                           {"edge fit with lines (edge_degree 1), decimate 1", CornerRefine::kEdgeFit, 1, 1}};
  if (!g_decimate1_only)
    m.insert(m.end(), {{"raw AprilTag 3.3, decimate 2", CornerRefine::kNone, 2}, {"edge fit, decimate 2", CornerRefine::kEdgeFit, 2}});
  return m;
}

struct Run {  // one method over one seed's views
  std::vector<double> err;
  int corners = 0, found = 0, tags_truth = 0, tags_complete = 0;
  double time_s = 0;
  int frames = 0;
};

struct Corner {  // for the dump
  double err = 0, raw_err = NAN;
  std::string where;
  Eigen::Vector2d truth, got, raw;
};

// The tag (row-major among the board's tags) and corner of each lattice point of a gap = tag board.
std::vector<std::pair<int, int>> point_owner(const BoardDefinition& b) {
  std::vector<std::pair<int, int>> owner(static_cast<std::size_t>(b.width_n * b.height_n), {-1, -1});
  for (int id = b.first_id; id < b.first_id + board_tag_count(b); ++id) {
    const auto idx = aprilgrid_corner_indices(b, id);
    for (int k = 0; k < 4; ++k)
      if (idx[static_cast<std::size_t>(k)] >= 0) owner[static_cast<std::size_t>(idx[static_cast<std::size_t>(k)])] = {id, k};
  }
  return owner;
}

void score(const GridObservation& g, const test::Scene& s, const BoardDefinition& b, Run& r,
           std::vector<Corner>* dump, const GridObservation* raw) {
  const auto owner = point_owner(b);
  std::map<int, std::pair<int, int>> per_tag;  // id -> (truth corners, found corners)
  for (std::size_t i = 0; i < g.points.size(); ++i) {
    if (s.view.truth_px[i].z() < 0) continue;
    ++r.corners;
    auto& t = per_tag[owner[i].first];
    ++t.first;
    if (g.points[i].z() < 0) continue;
    ++r.found;
    ++t.second;
    const double e = (g.points[i].head<2>() - s.view.truth_px[i].head<2>()).norm();
    r.err.push_back(e);
    if (dump) {
      Corner c;
      c.err = e;
      c.truth = s.view.truth_px[i].head<2>();
      c.got = g.points[i].head<2>();
      c.raw = raw && raw->points[i].z() >= 0 ? Eigen::Vector2d(raw->points[i].head<2>()) : Eigen::Vector2d(NAN, NAN);
      c.raw_err = (c.raw - c.truth).norm();
      c.where = s.lens + " pose " + std::to_string(s.pose) + " tag " + std::to_string(owner[i].first) + " corner " +
                std::to_string(owner[i].second);
      dump->push_back(c);
    }
  }
  for (const auto& [id, t] : per_tag) {
    if (t.first < 4) continue;  // a tag partly outside the view
    ++r.tags_truth;
    if (t.second == 4) ++r.tags_complete;
  }
}

struct Range {
  double med, lo, hi;
};
Range range(std::vector<double> v) {
  if (v.empty()) return {NAN, NAN, NAN};
  std::sort(v.begin(), v.end());
  return {bench::nearest_rank_quantile(v, 0.5), v.front(), v.back()};
}
// "median [min, max]" with `digits` decimals.
std::string fmt(const Range& r, int digits) {
  char a[128];
  std::snprintf(a, sizeof a, "%.*f [%.*f, %.*f]", digits, r.med, digits, r.lo, digits, r.hi);
  return a;
}

void renders(int seeds, int dump_k) {
  const BoardDefinition b = test::lattice_board();
  const CameraModel fish = test::stereographic200(), cv8 = test::opencv8_strong();
  const auto ms = methods();
  std::vector<std::vector<Run>> runs(ms.size());
  std::vector<std::vector<Corner>> worst(ms.size());
  for (int seed = 1; seed <= seeds; ++seed) {
    std::vector<test::Scene> scenes;
    const auto fp = test::fisheye_poses(), cp = test::opencv8_poses();
    if (g_pinhole) {  // like AprilTag's real images: a narrow lens, tags of 20-35 px
      const CameraModel pin = CameraModel::from_parameters("LENSMODEL_PINHOLE", {800, 800, 399.5, 299.5}, 800, 600);
      const std::vector<test::Pose> pp = {{0, 0, 1.0, 15, 5},  {10, 40, 1.0, 35, 20}, {15, 160, 1.1, 45, 40},
                                          {12, 250, 0.9, 25, 70}, {5, 80, 1.2, 20, 10}, {8, 320, 1.3, 55, 60},
                                          {10, 110, 1.1, 60, 30}, {3, 210, 1.4, 30, 0}};
      for (std::size_t i = 0; i < pp.size(); ++i)
        scenes.push_back(test::make_scene(b, pin, "pinhole", static_cast<int>(i), pp[i], static_cast<unsigned>(seed)));
    }
    for (std::size_t i = 0; i < fp.size() && !g_pinhole; ++i)
      scenes.push_back(test::make_scene(b, fish, "stereo200", static_cast<int>(i), fp[i], static_cast<unsigned>(seed)));
    for (std::size_t i = 0; i < cp.size() && !g_pinhole; ++i)
      scenes.push_back(test::make_scene(b, cv8, "opencv8", static_cast<int>(i), cp[i], static_cast<unsigned>(seed)));
    if (const char* dir = std::getenv("BENCH_REFINE_SAVE"))  // the views, to look at
      for (const auto& sc : scenes)
        save_gray_image(sc.view.image, std::string(dir) + "/" + sc.lens + "_" + std::to_string(sc.pose) + "_s" +
                                           std::to_string(seed) + ".png");
    for (std::size_t m = 0; m < ms.size(); ++m) {
      Run r;
      DetectOptions o;
      o.refine = ms[m].refine;
      o.quad_decimate = ms[m].decimate;
      o.edge_degree = ms[m].edge_degree;
      DetectOptions oraw = o;
      oraw.refine = CornerRefine::kNone;
      for (const auto& s : scenes) {
        const auto t0 = std::chrono::steady_clock::now();
        const GridObservation g = detect_board(s.view.image, b, o);
        r.time_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        ++r.frames;
        GridObservation raw;
        if (dump_k > 0) raw = detect_board(s.view.image, b, oraw);
        std::vector<Corner> cs;
        score(g, s, b, r, dump_k > 0 ? &cs : nullptr, &raw);
        if (std::getenv("BENCH_REFINE_VIEWS")) {  // per view, to see where the error comes from
          Run one;
          score(g, s, b, one, nullptr, nullptr);
          std::printf("  %s view %s %d: median %.3f p99 %.3f max %.3f corners %d/%d\n", ms[m].name.c_str(),
                      s.lens.c_str(), s.pose, bench::nearest_rank_quantile(one.err, 0.5), bench::nearest_rank_quantile(one.err, 0.99), bench::nearest_rank_quantile(one.err, 1.0),
                      one.found, one.corners);
        }
        for (auto& c : cs) c.where = "seed " + std::to_string(seed) + " " + c.where;
        worst[m].insert(worst[m].end(), cs.begin(), cs.end());
      }
      std::printf("seed %d %-32s median %.4f p99 %.4f max %.4f corners %d/%d tags %d/%d %.0f ms/frame\n", seed,
                  ms[m].name.c_str(), bench::nearest_rank_quantile(r.err, 0.5), bench::nearest_rank_quantile(r.err, 0.99), bench::nearest_rank_quantile(r.err, 1.0), r.found,
                  r.corners, r.tags_complete, r.tags_truth, 1e3 * r.time_s / r.frames);
      std::fflush(stdout);
      runs[m].push_back(r);
    }
  }
  std::printf("\nRenders: %d runs (seeds) x %s, 6x5 tag36h11 lattice; median [min, max] over runs\n", seeds,
              g_pinhole ? "8 pinhole views 800x600" : "16 views (8 stereographic 200 deg 1536x1536, 8 OPENCV8 1600x1200)");
  std::printf("| method | ms/frame | time vs raw | median px | p99 px | max px | corners found | tags complete |\n"
              "|---|---|---|---|---|---|---|---|\n");
  for (std::size_t m = 0; m < ms.size(); ++m) {
    std::vector<double> t, ratio, med, p99, mx, found, tags;
    for (std::size_t k = 0; k < runs[m].size(); ++k) {
      const Run& r = runs[m][k];
      t.push_back(1e3 * r.time_s / r.frames);
      ratio.push_back(r.time_s / runs[0][k].time_s);
      med.push_back(bench::nearest_rank_quantile(r.err, 0.5));
      p99.push_back(bench::nearest_rank_quantile(r.err, 0.99));
      mx.push_back(bench::nearest_rank_quantile(r.err, 1.0));
      found.push_back(r.found);
      tags.push_back(r.tags_complete);
    }
    std::printf("| %s | %s | %s | %s | %s | %s | %s of %d | %s of %d |\n", ms[m].name.c_str(), fmt(range(t), 0).c_str(),
                fmt(range(ratio), 2).c_str(), fmt(range(med), 3).c_str(), fmt(range(p99), 3).c_str(),
                fmt(range(mx), 3).c_str(), fmt(range(found), 0).c_str(), runs[m][0].corners,
                fmt(range(tags), 0).c_str(), runs[m][0].tags_truth);
  }
  for (std::size_t m = 0; m < ms.size() && dump_k > 0; ++m) {
    auto& w = worst[m];
    std::sort(w.begin(), w.end(), [](const Corner& a, const Corner& c) { return a.err > c.err; });
    std::printf("\nworst corners, %s:\n", ms[m].name.c_str());
    for (int i = 0; i < dump_k && i < static_cast<int>(w.size()); ++i)
      std::printf("  %.3f px (raw %.3f) %s truth (%.2f, %.2f) got (%.2f, %.2f) raw (%.2f, %.2f)\n", w[i].err,
                  w[i].raw_err, w[i].where.c_str(), w[i].truth.x(), w[i].truth.y(), w[i].got.x(), w[i].got.y(),
                  w[i].raw.x(), w[i].raw.y());
  }
}

// ---- AprilTag's real test images: reference corners at decimate 1, refine_edges 0, in
// AprilTag's convention (+0.5 px against ours) ----
using test::read_apriltag_reference;
using RefTag = test::ReferenceTag;

// Per corner: distance of each method's corner from the reference, and from raw decimate 1.
void real_images(const std::string& dir, int runs) {
  std::vector<std::string> jpgs;
  for (const auto& e : std::filesystem::directory_iterator(dir))
    if (e.path().extension() == ".jpg") jpgs.push_back(e.path().string());
  std::sort(jpgs.begin(), jpgs.end());
  std::vector<GrayImage> ims;
  std::vector<std::vector<RefTag>> refs;
  for (const auto& p : jpgs) {
    ims.push_back(load_gray_image(p));
    refs.push_back(read_apriltag_reference(p.substr(0, p.size() - 4) + ".txt"));
  }
  const auto ms = methods();
  std::vector<std::vector<double>> ms_frame(ms.size());
  std::printf("\nReal: AprilTag's %zu test images (%dx%d), corners vs the reference (AprilTag 3.x decimate 1, no "
              "refine_edges, shifted by -0.5 px into our convention); %d runs\n",
              jpgs.size(), ims.empty() ? 0 : ims[0].width, ims.empty() ? 0 : ims[0].height, runs);
  std::printf("| method | ms/frame | time vs raw | tags matched | median px from ref | p99 | max |\n|---|---|---|---|---|---|---|\n");
  std::vector<double> raw_times;
  for (std::size_t m = 0; m < ms.size(); ++m) {
    DetectOptions o;
    o.refine = ms[m].refine;
    o.quad_decimate = ms[m].decimate;
    o.edge_degree = ms[m].edge_degree;
    o.min_decision_margin = 0;
    o.max_hamming = 2;
    std::vector<double> d, times;
    int matched = 0, total = 0;
    for (int run = 0; run < runs; ++run) {
      double t = 0;
      for (std::size_t i = 0; i < ims.size(); ++i) {
        const auto t0 = std::chrono::steady_clock::now();
        const auto tags = detect_tags(ims[i], "tag36h11", o);
        t += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        if (run > 0) continue;
        if (!g_corners_dir.empty()) {  // for bench/judge_tag_corners.py
          const std::string stem = std::filesystem::path(jpgs[i]).stem().string();
          std::ofstream f(g_corners_dir + "/" + stem + ".method" + std::to_string(m) + ".txt");
          f << std::setprecision(10);
          for (const auto& tg : tags) {
            f << tg.id;
            for (const auto& c : tg.corners_px) f << " " << c.x() << " " << c.y();
            f << "\n";
          }
        }
        for (const auto& r : refs[i]) {  // ids repeat: the detection nearest in corners
          ++total;
          double best = 1e30;
          std::array<double, 4> bd{};
          for (const auto& tg : tags) {
            if (tg.id != r.id) continue;
            std::array<double, 4> e{};
            for (std::size_t k = 0; k < 4; ++k) e[k] = (tg.corners_px[k] - r.corners_px[k]).norm();
            const double worst = *std::max_element(e.begin(), e.end());
            if (worst < best) best = worst, bd = e;
          }
          if (best > 3) continue;  // not found
          ++matched;
          d.insert(d.end(), bd.begin(), bd.end());
        }
      }
      times.push_back(1e3 * t / static_cast<double>(ims.size()));
    }
    if (m == 0) raw_times = times;
    std::vector<double> ratio;
    for (std::size_t k = 0; k < times.size(); ++k) ratio.push_back(times[k] / raw_times[k]);
    std::printf("| %s | %s | %s | %d/%d | %.3f | %.3f | %.3f |\n", ms[m].name.c_str(), fmt(range(times), 1).c_str(),
                fmt(range(ratio), 2).c_str(), matched, total, bench::nearest_rank_quantile(d, 0.5), bench::nearest_rank_quantile(d, 0.99), bench::nearest_rank_quantile(d, 1.0));
    std::fflush(stdout);
  }
}

}  // namespace

int main(int argc, char** argv) {
  const char* s = bench::option(argc, argv, "--seeds");
  const char* d = bench::option(argc, argv, "--dump");
  const char* real = bench::option(argc, argv, "--real");
  const int seeds = s ? std::atoi(s) : 5;
  g_decimate1_only = bench::has_flag(argc, argv, "--decimate1");
  g_pinhole = bench::has_flag(argc, argv, "--pinhole");
  if (const char* w = bench::option(argc, argv, "--write-corners")) g_corners_dir = w;
  if (seeds > 0) renders(seeds, d ? std::atoi(d) : 0);
  if (real) real_images(real, 5);
  return 0;
}
