// skyshade bake: scene + dome -> basis store (docs/RUNTIME.md).
#include <cmath>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "args.hpp"
#include "cli_io.hpp"
#include "commands.hpp"
#include "skyshade/luminance/dome.hpp"
#include "skyshade/runtime/bake.hpp"
#include "skyshade/runtime/basis_store.hpp"
#include "skyshade/runtime/scene.hpp"

namespace skyshade::cli {

int run_bake(const Argv& argv) {
  const Args args(argv, {"scene", "dome", "out", "samples", "quantisation", "tile", "threads", "seed"},
                  {"json", "quiet"});
  if (!args.positionals().empty()) throw UsageError("unexpected argument '" + args.positionals()[0] + "'");
  const runtime::Scene scene = runtime::read_scene(args.required("scene"));
  const luminance::Dome dome = luminance::Dome::from_spec(args.required("dome"));
  const std::string out = args.required("out");
  const runtime::Quantisation q = runtime::parse_quantisation(args.value("quantisation").value_or("u8"));
  runtime::BakeOptions o;
  o.samples_per_cell = args.int_or("samples", o.samples_per_cell, 1);
  o.tile_size = args.int_or("tile", o.tile_size, 1);
  o.threads = args.threads_or("threads", o.threads);
  if (const auto seed = args.value("seed")) o.seed = parse_unsigned(*seed, "--seed");
  const bool quiet = args.flag("quiet");
  if (!quiet) {
    o.progress = [last = -1](double f) mutable {
      if (static_cast<int>(f * 100) == last) return;  // redraw only when the percentage moves
      last = static_cast<int>(f * 100);
      const int width = 40, filled = static_cast<int>(f * width);
      std::fprintf(stderr, "\rbake [%s%s] %5.1f %%", std::string(static_cast<std::size_t>(filled), '#').c_str(),
                   std::string(static_cast<std::size_t>(width - filled), '.').c_str(), 100 * f);
      if (f >= 1) std::fprintf(stderr, "\n");
    };
  }
  const runtime::Basis basis = runtime::bake(scene, dome, o);
  runtime::write_basis(out, basis, q);
  const runtime::BakeStats& s = basis.stats;
  if (args.flag("json")) {
    nlohmann::ordered_json j;
    j["out"] = out;
    j["dome"] = dome.spec();
    j["cells"] = dome.size();
    j["planes"] = scene.planes.size();
    j["model_triangles"] = scene.model.triangles.size();
    j["model_degenerate_dropped"] = scene.model_stats.degenerate_dropped;
    const runtime::MeshStats& ms = scene.model_stats;
    j["model"] = {{"source", scene.model_source}, {"format", ms.format}, {"with_albedo", scene.model.has_albedo()}};
    if (ms.format == "gltf" || ms.format == "glb")
      j["model"].update({{"scene", ms.scene}, {"nodes", ms.nodes}, {"primitives", ms.primitives}, {"materials", ms.materials},
                         {"textures_averaged", ms.textures_averaged}, {"textures_ignored", ms.textures_ignored}});
    j["samples_per_cell"] = o.samples_per_cell;
    j["quantisation"] = runtime::to_string(q);
    j["max_error"] = runtime::max_quantisation_error(q);
    j["seconds"] = s.seconds;
    j["rays"] = s.rays;
    j["rays_per_s"] = s.rays_per_s;
    j["rays_per_cpu_s"] = s.rays_per_cpu_s;
    j["threads"] = s.threads;
    j["pairs"] = s.pairs;
    j["pairs_below_horizon"] = s.pairs_below_horizon;
    j["pairs_culled"] = s.pairs_culled;
    j["pairs_traced_empty"] = s.pairs_traced_empty;
    j["tiles_stored"] = s.tiles_stored;
    std::cout << json_text(j) << "\n";
    return 0;
  }
  std::printf("baked %zu planes x %zu cells (%s), %zu triangles (%zu degenerate dropped) of %s (%s)\n", scene.planes.size(),
              dome.size(), dome.spec().c_str(), scene.model.triangles.size(), scene.model_stats.degenerate_dropped,
              scene.model_source.c_str(), scene.model_stats.format.c_str());
  std::printf("%.2f s, %llu rays, %.2f M rays/s on %d threads (%.2f M rays per CPU-second)\n", s.seconds,
              static_cast<unsigned long long>(s.rays), s.rays_per_s / 1e6, s.threads, s.rays_per_cpu_s / 1e6);
  std::printf("(cell, tile) pairs: %llu; below horizon %llu, culled %llu, traced empty %llu, stored %llu\n",
              static_cast<unsigned long long>(s.pairs), static_cast<unsigned long long>(s.pairs_below_horizon),
              static_cast<unsigned long long>(s.pairs_culled), static_cast<unsigned long long>(s.pairs_traced_empty),
              static_cast<unsigned long long>(s.tiles_stored));
  std::printf("wrote %s (%s, max error %.3g)\n", out.c_str(), runtime::to_string(q).c_str(),
              runtime::max_quantisation_error(q));
  return 0;
}

}  // namespace skyshade::cli
