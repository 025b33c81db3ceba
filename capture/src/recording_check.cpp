// Reading a recording's index and verifying its frames (docs/CAPTURE.md).
#include <nlohmann/json.hpp>

#include <sys/stat.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "recording_format.hpp"
#include "skyshade/base/resource_limits.hpp"
#include "skyshade/capture/crc32c.hpp"
#include "skyshade/capture/recording.hpp"
#include "skyshade/base/parse_number.hpp"
#include "skyshade/base/read_file.hpp"

namespace skyshade::capture {
namespace fs = std::filesystem;

const char* to_string(FrameLoad load) {
  switch (load) {
    case FrameLoad::Ok: return "ok";
    case FrameLoad::Missing: return "missing";
    case FrameLoad::Unreadable: return "unreadable";
    case FrameLoad::ChecksumMismatch: return "checksum mismatch";
  }
  return "unknown";
}

namespace {

// Index files and frames, each read whole; a recording is untrusted input.
constexpr std::uint64_t kMaxIndexFileBytes = 1ull << 30;
constexpr std::uint64_t kMaxFrameFileBytes = 1ull << 30;

bool missing(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) != 0 && errno == ENOENT;
}

// ok = false when the file does not exist; IoError when it is not a readable regular file.
std::string read_file(const std::string& path, bool& ok) {
  ok = !missing(path);
  if (!ok) return {};
  return read_regular_file(path, kMaxIndexFileBytes, "recording file");
}

// The entries of DIR/<cam>/data/ (names), empty when it cannot be listed.
std::vector<std::string> data_files(const std::string& cam_dir) {
  std::vector<std::string> out;
  std::error_code ec;
  for (fs::directory_iterator it(cam_dir + "/data", ec), end; !ec && it != end; it.increment(ec))
    out.push_back(it->path().filename().string());
  return out;
}

std::string unchecked(const CameraIndex& cam, const std::string& dir) {
  const std::size_t n = data_files(dir + "/" + cam.dir).size();
  return n == 0 ? std::string() : "; " + std::to_string(n) + " files in " + cam.dir + "/data/ not checked";
}

void read_camera_index(const std::string& dir, CameraIndex& cam) {
  const std::string cam_path = dir + "/" + cam.dir;
  struct stat st {};
  if (::stat(cam_path.c_str(), &st) != 0) {
    cam.problems.push_back(cam.dir + "/: " + (errno == ENOENT ? std::string("missing") : std::strerror(errno)) +
                           " (session.json lists it)");
    return;
  }
  if (!S_ISDIR(st.st_mode)) {
    cam.problems.push_back(cam.dir + "/: " + file_type_name(st.st_mode) + ", not a directory (session.json lists it)");
    return;
  }
  const std::string path = cam_path + "/data.csv";
  std::string text;
  try {
    bool ok = false;
    text = read_file(path, ok);
    // The recorder creates data.csv, with its header, before it lists the camera: a listed
    // camera without one lost its index.
    if (!ok) {
      cam.problems.push_back(cam.dir + "/data.csv: missing (the recorder writes one for every camera)" +
                             unchecked(cam, dir));
      return;
    }
  } catch (const IoError& e) {
    cam.problems.push_back(e.what() + unchecked(cam, dir));
    return;
  }
  if (text.empty()) {
    cam.problems.push_back(cam.dir + "/data.csv: empty (not even its header line)" + unchecked(cam, dir));
    return;
  }
  std::size_t pos = 0;
  std::size_t line_no = 0;
  const std::uint64_t max_lines = resource_limits().max_frames + 1;  // the frames and the header
  while (pos < text.size()) {
    if (++line_no > max_lines)
      throw LimitExceeded("max_frames", cam.dir + "/data.csv has more than " + std::to_string(max_lines - 1) +
                                            " frame lines");
    const std::size_t nl = text.find('\n', pos);
    const bool complete = nl != std::string::npos;
    const std::string line = text.substr(pos, complete ? nl - pos : std::string::npos);
    pos = complete ? nl + 1 : text.size();
    const bool last = pos >= text.size();
    const std::string where = "data.csv:" + std::to_string(line_no) + ": ";
    if (line_no == 1 && !line.empty() && line[0] == '#') continue;  // the header
    if (line_no == 1) cam.bad_lines.push_back(where + "no header line (a recorder's index starts with '#t_ns,...')");
    if (complete && (line.empty() || line[0] == '#')) {
      // Neither a frame nor a cut write: the recorder writes a header once, then frame lines.
      cam.bad_lines.push_back(where + (line.empty() ? "empty line" : "a '#' line after the header"));
      continue;
    }
    std::string why;
    bool torn = true;
    auto entry = complete ? detail::parse_index_line(line, why, &torn) : std::nullopt;
    if (!complete) why = "no newline (cut mid-append)";
    if (entry) {
      entry->line = line_no;
      entry->meta.camera_id = cam.info.camera_id;
      cam.entries.push_back(std::move(*entry));
    } else if (last && torn) {
      cam.torn_tail = true;
      cam.torn_tail_text = where + why;
    } else {
      cam.bad_lines.push_back(where + why);
    }
  }
}

}  // namespace

RecordingIndex read_recording_index(const std::string& dir) {
  const std::string session_path = dir + "/session.json";
  bool ok = false;
  const std::string text = read_file(session_path, ok);
  if (!ok) throw IoError("not a recording: cannot read " + session_path);
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw ParseError(session_path + ": " + e.what());
  }
  RecordingIndex r;
  r.dir = dir;
  try {
    if (j.value("format", std::string()) != kRecordingFormat)
      throw ParseError(session_path + ": format is not '" + std::string(kRecordingFormat) + "'");
    // base::json_integer, not get<>(): a float beyond 64 bits converted to int64 is undefined
    // (3.8e25 as start_monotonic_ns: found by fuzz_recording).
    r.version = base::json_integer<int>(j.at("version"), session_path + ": version");
    if (r.version < 1 || r.version > kRecordingVersion)
      throw ParseError(session_path + ": version " + std::to_string(r.version) +
                       " (this build reads 1.." + std::to_string(kRecordingVersion) + ")");
    r.closed = j.contains("closed");
    r.stop_reason = j.value("stop_reason", std::string());
    r.start_monotonic_ns = base::json_integer<std::int64_t>(j.at("clocks").at("start_monotonic_ns"),
                                                            session_path + ": clocks.start_monotonic_ns");
    r.start_wall_ns =
        base::json_integer<std::int64_t>(j.at("clocks").at("start_wall_ns"), session_path + ": clocks.start_wall_ns");
    const auto& cameras = j.at("cameras");
    if (!cameras.is_array()) throw ParseError(session_path + ": 'cameras' is not an array");
    if (cameras.empty()) r.problems.push_back("session.json: 'cameras' is empty (the recording lists no camera)");
    std::map<std::string, std::size_t> listed;  // dir -> index in 'cameras'
    for (std::size_t k = 0; k < cameras.size(); ++k) {
      const auto& c = cameras[k];
      CameraIndex cam;
      cam.dir = c.at("dir").get<std::string>();
      if (cam.dir.empty() || cam.dir.find('/') != std::string::npos || cam.dir[0] == '.')
        throw ParseError(session_path + ": camera dir '" + cam.dir + "'");
      if (const auto [it, fresh] = listed.emplace(cam.dir, k); !fresh) {
        r.problems.push_back("session.json: cameras[" + std::to_string(k) + "] lists '" + cam.dir +
                             "' again (cameras[" + std::to_string(it->second) + "]); read once");
        continue;
      }
      cam.info.camera_id = c.value("camera_id", std::string());
      cam.info.vendor = c.value("vendor", std::string());
      cam.info.model = c.value("model", std::string());
      cam.info.serial = c.value("serial", std::string());
      cam.info.kind = c.value("kind", std::string());
      if (c.contains("settings"))
        cam.settings = c.at("settings").get<std::map<std::string, std::string>>();
      r.cameras.push_back(std::move(cam));
    }
  } catch (const nlohmann::json::exception& e) {
    throw ParseError(session_path + ": " + e.what());
  }
  for (auto& cam : r.cameras) read_camera_index(dir, cam);
  // Camera folders the recorder made (cam<k>) that session.json does not name: frames nobody
  // would check or replay.
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    std::error_code type_ec;
    if (name.size() < 4 || name.compare(0, 3, "cam") != 0 ||
        name.find_first_not_of("0123456789", 3) != std::string::npos || !it->is_directory(type_ec))
      continue;
    bool is_listed = false;
    for (const auto& cam : r.cameras) is_listed = is_listed || cam.dir == name;
    if (!is_listed)
      r.warnings.push_back(name + "/: a camera folder session.json does not list (" +
                           std::to_string(data_files(dir + "/" + name).size()) + " files in its data/, not checked)");
  }
  std::sort(r.warnings.begin(), r.warnings.end());
  return r;
}

FrameLoad load_frame(const std::string& camera_dir, const IndexEntry& entry, Frame& frame,
                     std::string* why) {
  frame = entry.meta;
  frame.data.clear();
  auto fail = [&](FrameLoad l, const std::string& text) {
    if (why) *why = text;
    return l;
  };
  if (entry.file.empty()) {
    if (entry.bytes != 0)
      return fail(FrameLoad::Missing, "index names no file for " + std::to_string(entry.bytes) + " bytes");
    return FrameLoad::Ok;
  }
  const std::string path = camera_dir + "/data/" + entry.file;
  if (missing(path)) return fail(FrameLoad::Missing, path + " missing");
  std::vector<std::uint8_t> file;
  try {
    // Not std::ifstream: on a directory its read throws std::ios_base::failure; a FIFO blocks.
    file = read_regular_file<std::vector<std::uint8_t>>(path, kMaxFrameFileBytes, "frame file");
  } catch (const IoError& e) {
    return fail(FrameLoad::Unreadable, e.what());
  }
  const std::string ext = fs::path(entry.file).extension().string();
  std::string decode_why;
  if (!detail::decode_frame_file(file, ext.empty() ? "" : ext.substr(1), entry.meta, frame.data,
                                 decode_why))
    return fail(FrameLoad::Unreadable, path + ": " + decode_why);
  if (frame.data.size() != entry.bytes)
    return fail(FrameLoad::Unreadable, path + ": " + std::to_string(frame.data.size()) +
                                           " bytes, index says " + std::to_string(entry.bytes));
  const std::uint32_t crc = crc32c(frame.data.data(), frame.data.size());
  if (crc != entry.crc32c) {
    char buf[64];
    std::snprintf(buf, sizeof buf, ": CRC-32C %08x, index says %08x", crc, entry.crc32c);
    return fail(FrameLoad::ChecksumMismatch, path + buf);
  }
  return FrameLoad::Ok;
}

CheckReport check_recording(const std::string& dir,
                            const std::function<void(std::uint64_t, std::uint64_t)>& progress) {
  const RecordingIndex index = read_recording_index(dir);
  CheckReport r;
  r.dir = dir;
  r.version = index.version;
  r.closed = index.closed;
  r.stop_reason = index.stop_reason;
  r.problems = index.problems;
  r.warnings = index.warnings;
  std::uint64_t total = 0;
  for (const auto& c : index.cameras) total += c.entries.size();
  std::uint64_t checked = 0;
  for (const auto& cam : index.cameras) {
    CameraCheck cc;
    cc.dir = cam.dir;
    cc.camera_id = cam.info.camera_id;
    cc.torn_tail = cam.torn_tail;
    cc.bad_lines = cam.bad_lines;
    cc.problems = cam.problems;
    const std::string cam_dir = dir + "/" + cam.dir;
    std::map<std::string, std::size_t> named;  // file -> first line naming it
    std::map<std::pair<std::uint64_t, std::int64_t>, std::size_t> seen;  // (sequence, host ns) -> line
    bool have_prev = false;
    std::uint64_t prev_seq = 0;
    std::int64_t prev_t = 0;
    std::size_t prev_line = 0;
    std::size_t seq_backs = 0;
    Frame frame;
    for (const auto& e : cam.entries) {
      ++cc.frames;
      ++cc.by_status[to_string(e.meta.status)];
      // The same frame twice (a line appended again, an index pasted together): every frame
      // file has its own name and every capture its own (sequence, host time).
      std::size_t first = 0;
      if (!e.file.empty()) {
        const auto [it, fresh] = named.emplace(e.file, e.line);
        if (!fresh) first = it->second;
      }
      if (const auto [it, fresh] = seen.emplace(std::make_pair(e.meta.sequence, e.meta.t.host_monotonic_ns), e.line);
          !fresh && first == 0)
        first = it->second;
      if (first != 0) {
        ++cc.duplicates;
        r.damage.push_back({cam.dir, e.line, e.file, "duplicate: the frame of line " + std::to_string(first) + " again"});
        ++checked;
        if (progress && (checked % 64 == 0 || checked == total)) progress(checked, total);
        continue;
      }
      if (have_prev) {
        if (e.meta.sequence > prev_seq + 1) {
          cc.sequence_gaps += e.meta.sequence - prev_seq - 1;
          ++cc.gap_events;
        }
        if (e.meta.sequence < prev_seq && ++seq_backs <= 10)
          r.warnings.push_back(cam.dir + "/data.csv:" + std::to_string(e.line) + ": sequence " +
                               std::to_string(e.meta.sequence) + " after " + std::to_string(prev_seq) + " (line " +
                               std::to_string(prev_line) + "): the device restarted its count or lines are out of order");
        if (e.meta.t.host_monotonic_ns < prev_t) ++cc.reorders;
      }
      have_prev = true;
      prev_seq = e.meta.sequence;
      prev_t = e.meta.t.host_monotonic_ns;
      prev_line = e.line;
      std::string why;
      const FrameLoad load = load_frame(cam_dir, e, frame, &why);
      if (load != FrameLoad::Ok) {
        ++cc.damaged;
        r.damage.push_back({cam.dir, e.line, e.file, std::string(to_string(load)) + ": " + why});
      } else if (e.meta.status == FrameStatus::Good) {
        ++cc.good_frames;
      }
      ++checked;
      if (progress && (checked % 64 == 0 || checked == total)) progress(checked, total);
    }
    if (cam.problems.empty())
      for (const auto& name : data_files(cam_dir))
        if (named.count(name) == 0) ++cc.orphan_files;
    if (seq_backs > 10)
      r.warnings.push_back(cam.dir + "/data.csv: sequence goes back " + std::to_string(seq_backs) + " times in all");
    for (const auto& b : cam.bad_lines) r.damage.push_back({cam.dir, 0, "", "index " + b});
    for (const auto& p : cam.problems) r.damage.push_back({cam.dir, 0, "", p});
    r.frames += cc.frames;
    r.good_frames += cc.good_frames;
    r.damaged += cc.damaged + cc.bad_lines.size() + cc.duplicates + cc.problems.size();
    r.cameras.push_back(std::move(cc));
  }
  r.damaged += r.problems.size();
  return r;
}

}  // namespace skyshade::capture
