// skyshade cameras: the Aravis (GigE Vision, USB3 Vision) and V4L2 cameras this machine reaches.
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/capture/aravis_source.hpp"
#include "skyshade/capture/v4l2.hpp"

namespace skyshade::cli {
int run_cameras(const Argv& argv) {
  const Args args(argv, {}, {"json"});
  if (!args.positionals().empty()) throw UsageError("cameras takes no positional arguments");
  const auto aravis = capture::list_aravis_devices();
  const auto v4l2 = capture::list_v4l2_devices();
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    nlohmann::ordered_json cams = nlohmann::ordered_json::array();
    auto base = [](const capture::DeviceInfo& d) {
      nlohmann::ordered_json c;
      c["camera"] = d.camera_id;
      c["kind"] = d.kind;
      c["protocol"] = d.protocol;
      c["vendor"] = d.vendor;
      c["model"] = d.model;
      c["serial"] = d.serial;
      c["address"] = d.address;
      return c;
    };
    for (const auto& d : aravis) cams.push_back(base(d));
    for (const auto& d : v4l2) {
      auto c = base(d.info);
      c["formats"] = d.formats;
      if (!d.problem.empty()) c["problem"] = d.problem;
      cams.push_back(c);
    }
    j["cameras"] = cams;
    j["aravis"] = aravis.size();
    j["v4l2"] = v4l2.size();
    std::cout << json_text(j) << "\n";
    return 0;
  }
  if (aravis.empty() && v4l2.empty()) {
    std::printf("no cameras: no GigE Vision or USB3 Vision device answered Aravis discovery, and\n"
                "no /dev/video* capture node exists\n");
    return 0;
  }
  for (const auto& d : aravis)
    std::printf("%-40s %-10s %s %s serial %s at %s\n", d.camera_id.c_str(), d.protocol.c_str(),
                d.vendor.c_str(), d.model.c_str(), d.serial.c_str(), d.address.c_str());
  for (const auto& d : v4l2) {
    if (!d.problem.empty()) {
      std::printf("%-40s V4L2       (%s)\n", d.info.camera_id.c_str(), d.problem.c_str());
      continue;
    }
    std::string fmts;
    for (const auto& f : d.formats) fmts += (fmts.empty() ? "" : ",") + f;
    std::printf("%-40s V4L2       %s (%s) %s formats %s\n", d.info.camera_id.c_str(),
                d.info.model.c_str(), d.info.vendor.c_str(), d.info.serial.c_str(), fmts.c_str());
  }
  if (!v4l2.empty()) std::printf("(* = a format skyshade captures without loss)\n");
  return 0;
}

}  // namespace skyshade::cli
