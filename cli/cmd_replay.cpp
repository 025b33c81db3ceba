// skyshade replay: a recorded session through the session loop (skyshade/session/loop.hpp). The
// recording's sky camera (its brackets by bracket_id) and, with --scene, its HMD camera feed the
// loop in recorded order; the loop writes the records and the report.
#include <string>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "session_loop.hpp"
#include "skyshade/session/recording_feed.hpp"

namespace skyshade::cli {

int run_replay(const Argv& argv) {
  const Args args(argv, session_value_options({"camera", "hmd-camera", "truth"}), session_flags());
  if (args.positionals().size() != 1) throw UsageError("replay: expected one recording directory");
  const std::string dir = args.positionals()[0];
  refuse_out_inside_input(args.required("out"), dir);  // it would write into the recording it reads
  session::RecordingFeedOptions fo;
  fo.sky_camera = args.value("camera").value_or("");
  fo.hmd_half = args.value("scene").has_value();
  fo.hmd_camera = args.value("hmd-camera").value_or("");
  session::RecordingFeed recording(dir, fo);
  const int rc = run_session(args, recording.feed(), dir);
  recording.stop();
  return rc;
}

}  // namespace skyshade::cli
