// The live loop as the wearer sees it (issue 24 item 5): a long simulated session (>= 3000 HMD
// frames at 30 fps, a sky bracket every 2 s, the sun's clock sped up so its shadows cross
// several texels, a sky going clear -> overcast -> clear, the tags out of view for a while every
// 20 s) replayed by `skyshade live` at real time, both cameras paced from the recording. Per HMD
// frame: latency (its release by the pacing -> composited) and the frame's own work with the pose
// counted; frames dropped (the loop keeps the newest frame when it falls behind). Each loop given
// with --loop runs on the same recording, one after the other, --runs times: the table gives the
// median over runs of each statistic, and its range.
//   bench_long_session SKYSHADE_EXE SESSION_DIR [--make] [--loop NAME=FLAGS]... [--runs N (2)]
//                      [--speed X (1)] [--out DIR (/tmp/bench_long_session)] [--json]
// --make (re)creates SESSION_DIR with `skyshade session simulate` (the command is printed).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "bench_common.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::vector<std::string> args_named(int argc, char** argv, const char* name) {
  std::vector<std::string> v;
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == name) v.push_back(argv[i + 1]);
  return v;
}

std::string quoted(const std::string& s) { return "'" + s + "'"; }

void run_or_throw(const std::string& command) {
  if (std::system(command.c_str()) != 0) throw std::runtime_error("failed: " + command);
}

// The long session: 50 brackets 2 s apart (100 s), 60 HMD frames after each at 30 fps, a new
// view every 3rd frame (rendering 3000 views would take most of an hour here), the sun's clock
// 30x (50 minutes of sun: shadows 30 m long move ~3 m), the tags out of view 1.5 s in every 20.
std::string make_command(const std::string& exe, const fs::path& dir) {
  return quoted(exe) +
         " session simulate --model fixtures/camera-models/allsky768-stereographic.cameramodel"
         " --hmd-model fixtures/camera-models/hmd1280-opencv8.cameramodel --lat 34.47 --lon 135.81 --height 140"
         " --time 2026-06-21T09:00:00+09:00 --interval-s 2 --brackets 50 --sun-time-scale 30"
         " --cie-types 12,12,12,7,5,3,1,1,1,3,5,7,12,12,12 --dome geodesic:8 --hmd-frames 60 --hmd-fps 30"
         " --hmd-render-every 3 --hmd-supersample 1 --tags-lost-every 20 --tags-lost-for 1.5 --out " +
         quoted(dir.string());
}

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const double pos = q * static_cast<double>(v.size() - 1);
  const std::size_t i = static_cast<std::size_t>(pos);
  const double f = pos - static_cast<double>(i);
  return i + 1 < v.size() ? v[i] * (1 - f) + v[i + 1] * f : v[i];
}

double mean_of(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? kNaN : s / static_cast<double>(v.size());
}

// One run's figures, by name (the table's columns).
using Figures = std::map<std::string, double>;

void describe(Figures& f, const std::string& what, const std::vector<double>& v) {
  f[what + " mean"] = mean_of(v);
  f[what + " p50"] = quantile(v, 0.5);
  f[what + " p95"] = quantile(v, 0.95);
  f[what + " p99"] = quantile(v, 0.99);
  f[what + " max"] = v.empty() ? kNaN : *std::max_element(v.begin(), v.end());
}

Figures run_once(const std::string& exe, const fs::path& session, const std::string& basis, const std::string& flags,
                 double speed, const fs::path& out) {
  fs::remove_all(out);
  const std::string rec = (session / "recording").string();
  const json summary = json::parse(skyshade::bench::last_line_of(
      quoted(exe) + " live --sky " + quoted("replay:" + rec) + " --hmd " + quoted("replay:" + rec) + " --site " +
      quoted((session / "site.json").string()) + " --scene " + quoted((session / "scene.json").string()) + " --basis " +
      quoted(basis) + " --radiometry " + quoted(rec + "/radiometry.json") + " --replay-speed " + std::to_string(speed) +
      " --max-sky-age-s 3600 --quiet --json --out " + quoted(out.string()) + " " + flags));
  std::vector<double> latency, work, locate, sky, recombine, shade, composite, decode, step;
  // The set-up (the sky table's build, the first bracket): the loop without the sky thread waits
  // for it, and the HMD frames released meanwhile are dropped but the newest; with it (latest
  // sky) they pass through unaltered. The statistics start after the first composited frame;
  // drops after it are the gaps in the processed frames' sequence numbers.
  double composited = 0, pose_lost = 0, frames = 0, before_first = 0, dropped_after = 0;
  bool started = false;
  std::uint64_t previous_sequence = 0;
  std::ifstream in(out / "hmd.jsonl");
  for (std::string line; std::getline(in, line);) {
    if (line.empty()) continue;
    const json j = json::parse(line);
    ++frames;
    const std::string state = j.value("state", "");
    const std::uint64_t sequence = j.value("sequence", std::uint64_t{0});
    if (!started) {
      ++before_first;
      if (state == "composited") ++composited, started = true, previous_sequence = sequence;
      continue;
    }
    if (sequence > previous_sequence + 1) dropped_after += static_cast<double>(sequence - previous_sequence - 1);
    previous_sequence = sequence;
    if (state == "composited") ++composited;
    if (state == "pose_lost") ++pose_lost;
    if (!j.contains("ms")) continue;
    const json& ms = j["ms"];
    if (j.contains("latency_ms")) latency.push_back(j["latency_ms"].get<double>());
    work.push_back(ms["work"].get<double>() + ms["locate"].get<double>());
    locate.push_back(ms["locate"].get<double>());
    sky.push_back(ms["sky"].get<double>());
    recombine.push_back(ms["recombine"].get<double>());
    shade.push_back(ms["shade"].get<double>());
    composite.push_back(ms["composite"].get<double>());
    decode.push_back(ms.value("decode", 0.0));
    step.push_back(ms.value("step", 0.0));
  }
  Figures f;
  f["frames"] = frames;
  f["dropped"] = summary.value("frames_dropped", 0.0);
  f["dropped after start-up"] = dropped_after;
  f["composited"] = composited;
  f["start-up frames"] = before_first;
  f["pose lost"] = pose_lost;
  describe(f, "latency", latency);
  describe(f, "work", work);
  f["latency > 33 ms"] = static_cast<double>(std::count_if(latency.begin(), latency.end(), [](double x) { return x > 33; }));
  f["latency > 50 ms"] = static_cast<double>(std::count_if(latency.begin(), latency.end(), [](double x) { return x > 50; }));
  f["locate mean"] = mean_of(locate);
  f["sky mean"] = mean_of(sky);
  f["recombine mean"] = mean_of(recombine);
  f["shade mean"] = mean_of(shade);
  f["composite mean"] = mean_of(composite);
  f["decode mean"] = mean_of(decode);
  f["step mean"] = mean_of(step);
  f["sky max"] = sky.empty() ? kNaN : *std::max_element(sky.begin(), sky.end());
  return f;
}

// "median [min-max]" of one figure over runs.
std::string spread(const std::vector<Figures>& runs, const std::string& key, int decimals) {
  std::vector<double> v;
  for (const Figures& f : runs) v.push_back(f.at(key));
  char a[64], b[64], c[64];
  std::snprintf(a, sizeof a, "%.*f", decimals, quantile(v, 0.5));
  if (v.size() == 1) return a;
  std::snprintf(b, sizeof b, "%.*f", decimals, *std::min_element(v.begin(), v.end()));
  std::snprintf(c, sizeof c, "%.*f", decimals, *std::max_element(v.begin(), v.end()));
  return std::string(a) + " [" + b + "-" + c + "]";
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: bench_long_session SKYSHADE_EXE SESSION_DIR [--make] [--loop NAME=FLAGS]... [--runs N] [--speed X] [--out DIR] [--json]\n");
    return 2;
  }
  try {
    const std::string exe = argv[1];
    const fs::path session = argv[2];
    const int runs = std::stoi(skyshade::bench::option_or(argc, argv, "--runs", "2"));
    const double speed = std::stod(skyshade::bench::option_or(argc, argv, "--speed", "1"));
    const fs::path out = skyshade::bench::option_or(argc, argv, "--out", "/tmp/bench_long_session");
    if (skyshade::bench::has_flag(argc, argv, "--make") || !fs::exists(session / "recording")) {
      fs::remove_all(session);
      const std::string cmd = make_command(exe, session);
      std::fprintf(stderr, "bench_long_session: %s\n", cmd.c_str());
      run_or_throw(cmd + " >/dev/null");
    }
    fs::create_directories(out);
    const std::string basis = (out / "pagoda.basis").string();
    if (!fs::exists(basis)) {
      std::fprintf(stderr, "bench_long_session: baking the basis ...\n");
      run_or_throw(quoted(exe) + " bake --scene " + quoted((session / "scene.json").string()) +
                   " --dome geodesic:8 --samples 4 --out " + quoted(basis) + " >/dev/null");
    }
    std::vector<std::pair<std::string, std::string>> loops;
    for (const std::string& l : args_named(argc, argv, "--loop")) {
      const auto eq = l.find('=');
      loops.emplace_back(l.substr(0, eq), eq == std::string::npos ? "" : l.substr(eq + 1));
    }
    if (loops.empty()) loops = {{"the loop as built (defaults)", ""}};
    // Interleaved (loop A, loop B, loop A, ...) so that a slow spell of the machine falls on both.
    std::vector<std::vector<Figures>> figures(loops.size());
    for (int r = 0; r < runs; ++r)
      for (std::size_t l = 0; l < loops.size(); ++l) {
        std::fprintf(stderr, "bench_long_session: run %d/%d of '%s' ...\n", r + 1, runs, loops[l].first.c_str());
        figures[l].push_back(run_once(exe, session, basis, loops[l].second, speed,
                                      out / ("loop" + std::to_string(l) + "-run" + std::to_string(r))));
      }

    std::printf("Long session %s replayed at %.3gx by `skyshade live` (both cameras paced from the recording); median [range] over %d run(s)\n\n",
                session.string().c_str(), speed, runs);
    std::printf("| loop | HMD frames | dropped in all | of them after start-up | start-up frames | composited | pose lost | latency mean ms | p50 | p95 | p99 | max | > 33 ms | > 50 ms |\n");
    std::printf("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for (std::size_t l = 0; l < loops.size(); ++l) {
      const auto& f = figures[l];
      std::printf("| %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s |\n", loops[l].first.c_str(),
                  spread(f, "frames", 0).c_str(), spread(f, "dropped", 0).c_str(), spread(f, "dropped after start-up", 0).c_str(),
                  spread(f, "start-up frames", 0).c_str(),
                  spread(f, "composited", 0).c_str(),
                  spread(f, "pose lost", 0).c_str(), spread(f, "latency mean", 1).c_str(),
                  spread(f, "latency p50", 1).c_str(), spread(f, "latency p95", 1).c_str(),
                  spread(f, "latency p99", 1).c_str(), spread(f, "latency max", 1).c_str(),
                  spread(f, "latency > 33 ms", 0).c_str(), spread(f, "latency > 50 ms", 0).c_str());
    }
    std::printf("\n| loop | work+pose mean ms | p50 | p95 | p99 | max | decode | pose | S_i+sun | recomb. | shading | composite | S_i+sun max | whole step |\n");
    std::printf("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for (std::size_t l = 0; l < loops.size(); ++l) {
      const auto& f = figures[l];
      std::printf("| %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s |\n", loops[l].first.c_str(),
                  spread(f, "work mean", 1).c_str(), spread(f, "work p50", 1).c_str(), spread(f, "work p95", 1).c_str(),
                  spread(f, "work p99", 1).c_str(), spread(f, "work max", 1).c_str(), spread(f, "decode mean", 2).c_str(),
                  spread(f, "locate mean", 2).c_str(), spread(f, "sky mean", 2).c_str(),
                  spread(f, "recombine mean", 2).c_str(), spread(f, "shade mean", 2).c_str(),
                  spread(f, "composite mean", 2).c_str(), spread(f, "sky max", 1).c_str(), spread(f, "step mean", 2).c_str());
    }
    std::printf("\nStart-up: the frames up to the first composited one (the loop without the sky thread waits for its first sky and drops the frames released meanwhile; with it, in latest-sky mode, they pass through unaltered).\n");
    std::printf("Every other statistic is over the frames after it (composited counts every frame).\n");
    std::printf("whole step: decode to the frame's records written (its PNG too, unless --no-frames), the loop's own time per frame.\n");
    std::printf("work+pose: the frame's own work on the HMD path (pose, and the sky's share where the loop runs it there);"
                " latency: release by the pacing -> composited\n");
    std::printf("goals: p99 latency <= 33 ms, no frame over 50 ms, no frame dropped at 1x\n");
    if (skyshade::bench::has_flag(argc, argv, "--json")) {
      json js = json::array();
      for (std::size_t l = 0; l < loops.size(); ++l) js.push_back({{"loop", loops[l].first}, {"flags", loops[l].second}, {"runs", figures[l]}});
      std::printf("%s\n", json{{"loops", js}}.dump().c_str());
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_long_session: %s\n", e.what());
    return 1;
  }
}
