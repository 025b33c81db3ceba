// skyshade relight: basis store + one sky -> alpha per plane (EXR), docs/RUNTIME.md.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/error.hpp"
#include "skyshade/luminance/radiance_skyvec.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/recombine.hpp"

namespace skyshade::cli {

int run_relight(const Argv& argv) {
  const Args args(argv, {"basis", "sky", "radiance-skyvec", "out", "threads", "negligible", "planes", "kernel", "sun-edge-samples"},
                  {"json", "no-sun"});
  if (!args.positionals().empty()) throw UsageError("unexpected argument '" + args.positionals()[0] + "'");
  const auto t0 = std::chrono::steady_clock::now();
  const auto ms_since = [](std::chrono::steady_clock::time_point t) {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
  };
  const runtime::BasisStore store = runtime::BasisStore::open(args.required("basis"));
  const double ms_open = ms_since(t0);
  const auto t_sky = std::chrono::steady_clock::now();
  // The sky: skyshade-sky JSON (--sky), or a Radiance sky vector (--radiance-skyvec, the
  // basis baked on the same tregenza / reinhart:MF dome).
  if (args.value("sky").has_value() == args.value("radiance-skyvec").has_value())
    throw UsageError("give --sky SKY.json or --radiance-skyvec FILE (one of them)");
  const runtime::SkyFrame sky = args.value("sky") ? runtime::read_sky(*args.value("sky"))
                                                  : runtime::SkyFrame::of(luminance::read_radiance_skyvec(*args.value("radiance-skyvec")));
  const double ms_sky = ms_since(t_sky);
  const std::filesystem::path out = args.required("out");
  runtime::RecombineOptions o;
  o.threads = args.threads_or("threads", 0);
  o.negligible_relative = args.number_or("negligible", o.negligible_relative, Range::between(0, 1));
  o.sun = !args.flag("no-sun");
  if (const auto k = args.value("kernel")) o.kernel = runtime::parse_recombine_kernel(*k);
  o.sun_edge_samples = args.int_or("sun-edge-samples", o.sun_edge_samples, 1, 4096);
  // One frame: the packed copy (tens of ms to build) pays off only over many frames (replay, live).
  o.packed_layout = false;
  if (const auto names = args.value("planes")) {  // the planes in view; the rest are skipped
    o.plane_visible.assign(store.planes(), false);
    std::size_t start = 0;
    while (start <= names->size()) {
      const std::size_t comma = std::min(names->find(',', start), names->size());
      const std::string name = names->substr(start, comma - start);
      bool found = false;
      for (std::size_t j = 0; j < store.planes(); ++j)
        if (store.plane(j).plane.name == name) o.plane_visible[j] = found = true;
      if (!found) throw UsageError("--planes: the basis has no plane '" + name + "'");
      start = comma + 1;
    }
  }
  const auto t_setup = std::chrono::steady_clock::now();
  runtime::Recombiner rec(store, o);
  const double ms_setup = ms_since(t_setup);
  const std::vector<runtime::PlaneImage>& images = rec.run(sky);
  const runtime::RecombineStats& s = rec.stats();

  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) throw IoError("cannot create '" + out.string() + "': " + ec.message());
  const auto t_write = std::chrono::steady_clock::now();
  std::vector<std::string> written;
  for (std::size_t j = 0; j < images.size(); ++j) {
    if (!o.plane_visible.empty() && !o.plane_visible[j]) continue;
    const std::string path = (out / (store.plane(j).plane.name + ".exr")).string();
    write_alpha_exr(path, images[j]);
    written.push_back(path);
  }
  const double ms_write = ms_since(t_write);

  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["basis"] = args.required("basis");
    j["dome"] = store.dome_spec();
    j["quantisation"] = runtime::to_string(store.quantisation());
    j["max_quantisation_error"] = store.max_error();
    j["planes"] = written;
    j["sun"] = {{"visible", sky.sun_visible}, {"used", o.sun && sky.sun_visible}, {"rays", s.sun_rays},
                {"edge_texels", s.sun_edge_texels}};
    j["kernel"] = s.kernel;
    j["packed_layout"] = s.packed_layout;
    j["strips"] = {{"streamed", s.strips_streamed}, {"constant", s.strips_constant}, {"zero", s.strips_zero}};
    j["skips"] = {{"cells_used", s.cells_used},
                  {"cells_skipped_negligible", s.cells_skipped_negligible},
                  {"cells_below_horizon", s.cells_below_horizon},
                  {"entries_used", s.entries_used},
                  {"entries_skipped", s.entries_skipped},
                  {"tiles_empty", s.tiles_empty},
                  {"tiles_empty_kept", s.tiles_empty_kept},
                  {"planes_skipped_view", s.planes_skipped_view},
                  {"reused", s.reused},
                  {"skipped_weight_fraction", s.skipped_weight_fraction}};
    j["bytes_read"] = s.bytes_read;
    j["timings_ms"] = {{"open", ms_open}, {"sky", ms_sky}, {"setup", ms_setup}, {"sun", s.ms_sun},
                       {"sum", s.ms_sum},   {"recombine", s.ms_total}, {"write", ms_write}, {"total", ms_since(t0)}};
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("relit %zu planes (%s, %s, %s kernel): recombine %.2f ms (sum %.2f, sun %.2f), %.1f MB read\n",
              images.size(), store.dome_spec().c_str(), runtime::to_string(store.quantisation()).c_str(), s.kernel.c_str(),
              s.ms_total, s.ms_sum, s.ms_sun, static_cast<double>(s.bytes_read) / 1e6);
  std::printf("cells used %llu, negligible %llu, below horizon %llu; tiles empty %llu; sun rays %llu\n",
              static_cast<unsigned long long>(s.cells_used), static_cast<unsigned long long>(s.cells_skipped_negligible),
              static_cast<unsigned long long>(s.cells_below_horizon), static_cast<unsigned long long>(s.tiles_empty),
              static_cast<unsigned long long>(s.sun_rays));
  for (const auto& p : written) std::printf("wrote %s\n", p.c_str());
  return 0;
}

}  // namespace skyshade::cli
