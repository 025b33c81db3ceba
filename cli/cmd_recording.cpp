// skyshade recording check DIR [--json]: verifies every indexed frame (present, decodable, size,
// CRC-32C), counts per camera and status, gaps; exit 1 when anything indexed is damaged or a
// listed camera cannot be checked (no index, no folder, listed twice, no camera at all).
// Suspicious but legal things are warnings: stderr and the JSON's "warnings".
#include <nlohmann/json.hpp>

#include <iostream>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/capture/recording.hpp"

namespace skyshade::cli {

int run_recording(const Argv& argv) {
  if (argv.empty()) throw UsageError("recording: expected 'check DIR'");
  if (argv[0] != "check") throw UsageError("recording: unknown action '" + argv[0] + "' (check)");
  const Args args(Argv(argv.begin() + 1, argv.end()), {}, {"json", "quiet"});
  const std::string dir = args.positional(0, "DIR");
  if (args.positionals().size() > 1) throw UsageError("unexpected argument '" + args.positionals()[1] + "'");
  const bool quiet = args.flag("quiet");
  const capture::CheckReport r = capture::check_recording(dir, [&](std::uint64_t done, std::uint64_t total) {
    if (!quiet && total >= 1000 && (done % 1024 == 0 || done == total))
      std::cerr << "recording check: " << done << "/" << total << " frames\n";
  });
  // Legal but suspicious: said on stderr (and in the JSON), not counted as damage.
  for (const auto& w : r.warnings) std::cerr << "recording check: warning: " << w << "\n";
  for (const auto& p : r.problems) std::cout << "DAMAGED " << p << "\n";
  for (const auto& d : r.damage)
    std::cout << "DAMAGED " << d.camera << " line " << d.line << " " << d.file << ": " << d.why << "\n";
  for (const auto& c : r.cameras) {
    std::cout << c.dir << " (" << c.camera_id << "): " << c.frames << " frames, " << c.good_frames
              << " good, " << c.damaged << " damaged";
    for (const auto& [status, n] : c.by_status) std::cout << ", " << status << " " << n;
    std::cout << "; sequence gaps " << c.sequence_gaps << " in " << c.gap_events << " places, "
              << c.reorders << " timestamp reversals, " << c.orphan_files << " unindexed files"
              << (c.duplicates ? ", " + std::to_string(c.duplicates) + " duplicated index lines" : "")
              << (c.problems.empty() ? "" : ", NOT CHECKED: " + c.problems.front())
              << (c.torn_tail ? ", torn last index line (ignored)" : "") << "\n";
  }
  std::cout << (r.ok() ? "OK" : "DAMAGED") << ": " << r.frames << " frames, " << r.good_frames
            << " good, " << r.damaged << " damaged"
            << (r.closed ? "" : "; not closed cleanly (cut by a crash or still recording)")
            << (r.stop_reason.empty() ? "" : "; stopped early: " + r.stop_reason) << "\n";
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["dir"] = dir;
    j["version"] = r.version;
    j["ok"] = r.ok();
    j["closed"] = r.closed;
    j["stop_reason"] = r.stop_reason;
    j["frames"] = r.frames;
    j["good_frames"] = r.good_frames;
    j["damaged"] = r.damaged;
    nlohmann::ordered_json cams = nlohmann::ordered_json::array();
    for (const auto& c : r.cameras) {
      nlohmann::ordered_json cj;
      cj["dir"] = c.dir;
      cj["camera_id"] = c.camera_id;
      cj["frames"] = c.frames;
      cj["good_frames"] = c.good_frames;
      cj["damaged"] = c.damaged;
      cj["by_status"] = c.by_status;
      cj["sequence_gaps"] = c.sequence_gaps;
      cj["gap_events"] = c.gap_events;
      cj["reorders"] = c.reorders;
      cj["orphan_files"] = c.orphan_files;
      cj["torn_tail"] = c.torn_tail;
      cj["bad_index_lines"] = c.bad_lines;
      cj["bad_index_lines_not_listed"] = c.bad_lines_not_listed;
      cj["duplicates"] = c.duplicates;
      cj["problems"] = c.problems;
      cams.push_back(cj);
    }
    j["cameras"] = cams;
    nlohmann::ordered_json dmg = nlohmann::ordered_json::array();
    for (const auto& d : r.damage) dmg.push_back({{"camera", d.camera}, {"line", d.line}, {"file", d.file}, {"why", d.why}});
    j["damage"] = dmg;
    j["problems"] = r.problems;
    j["warnings"] = r.warnings;
    std::cout << json_text(j) << "\n";
  }
  return r.ok() ? 0 : 1;
}

}  // namespace skyshade::cli
