#pragma once
// A recording as the session loop's feed (`skyshade replay`): its sky camera's frames and,
// with the HMD half, its HMD camera's, in recorded order.
#include <memory>
#include <string>

#include "skyshade/session/loop.hpp"

namespace skyshade::session {

struct RecordingFeedOptions {
  std::string sky_camera;   // a camera dir or id; empty: the one whose settings say role=sky, else cam0
  bool hmd_half = false;    // feed the HMD camera's frames too
  std::string hmd_camera;   // with hmd_half; empty: the one whose settings say role=hmd
};

class RecordingFeed {
 public:
  // Reads the recording's index. InvalidArgument for a camera it does not have, IoError /
  // ParseError for the recording.
  RecordingFeed(const std::string& dir, const RecordingFeedOptions& options = {});
  ~RecordingFeed();
  RecordingFeed(const RecordingFeed&) = delete;
  RecordingFeed& operator=(const RecordingFeed&) = delete;

  SessionFeed& feed();  // valid while this lives; the replay starts at once
  void stop();          // ends the replay's reader (also on destruction)

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace skyshade::session
