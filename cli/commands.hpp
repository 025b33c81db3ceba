#pragma once
// One function per subcommand. Each returns the process exit code; errors are thrown
// (UsageError -> 2, skyshade::Error -> 1) and mapped in main().
#include <string>
#include <vector>

namespace skyshade::cli {

using Argv = std::vector<std::string>;

struct Command {
  const char* name;
  const char* summary;
  const char* usage;
  int (*run)(const Argv& args);
};

const std::vector<Command>& commands();

int run_model(const Argv& args);
int run_sun(const Argv& args);
int run_dome(const Argv& args);
int run_site(const Argv& args);
int run_demo(const Argv& args);
int run_radiometry(const Argv& args);
int run_sky(const Argv& args);
int run_luminance(const Argv& args);
int run_bake(const Argv& args);
int run_relight(const Argv& args);
// @anchor decl-detect
int run_board(const Argv& args);
int run_detect(const Argv& args);
// @anchor decl-solve
int run_calibrate(const Argv& args);
// @anchor decl-capture-record
int run_capture(const Argv& args);
int run_recording(const Argv& args);
// @anchor decl-capture-aravis
int run_cameras(const Argv& args);
// @anchor decl-register
int run_register(const Argv& args);
// @anchor decl-render
int run_render(const Argv& args);
// @anchor decl-session
int run_replay(const Argv& args);
int run_live(const Argv& args);
int run_sky_record(const Argv& args);  // skyshade sky record (cmd_sky_record.cpp)
int run_sky_target(const Argv& args);  // skyshade sky target (cmd_sky_target.cpp)
int run_session(const Argv& args);
int run_session_simulate(const Argv& args);  // skyshade session simulate

}  // namespace skyshade::cli
