#pragma once
// `skyshade replay` and `skyshade live` over the session library (skyshade/session/loop.hpp):
// the options both take, parsed into SessionLoopOptions, and the summary they print.
// docs/SESSION.md.
#include <initializer_list>
#include <set>
#include <string>

#include "args.hpp"
#include "skyshade/session/loop.hpp"

namespace skyshade::cli {

using session::FeedFrame;
using session::SessionFeed;
using session::SourceSummary;

// The session options from the command line; `data_dir` (a recording, or empty) gives the
// defaults for radiometry.json and the truth files. UsageError for what the line gets wrong.
session::SessionLoopOptions session_loop_options(const Args& args, const std::string& data_dir, bool hmd_half,
                                                 bool deterministic_default);

// The loop over `feed`, its summary on stdout (JSON with --json). Returns the exit code.
int run_session(const Args& args, SessionFeed& feed, const std::string& data_dir);

// The value options and flags every session command takes, plus `extra`.
std::set<std::string> session_value_options(std::initializer_list<const char*> extra);
std::set<std::string> session_flags(std::initializer_list<const char*> extra = {});

}  // namespace skyshade::cli
