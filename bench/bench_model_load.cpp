// Model loading: one mesh (the procedural pagoda, subdivided to ~1.3 M triangles) written as
// OBJ (text) and as GLB (binary glTF, y up), each read back by its reader (runtime::read_obj,
// own; runtime::read_gltf, tinygltf + our checks). Prints the median and range over runs and
// the largest vertex difference from the mesh written (the GLB holds floats bit for bit; the
// OBJ 9 significant digits). docs/BENCHMARKS.md "Model loading".
//
// usage: bench_model_load [SUBDIVISION (32)] [RUNS (5)] [DIR (/tmp)]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "skyshade/runtime/gltf_mesh.hpp"
#include "skyshade/runtime/mesh.hpp"

namespace {

using skyshade::runtime::Mesh;

void put32(std::string& s, std::uint32_t v) { s.append(reinterpret_cast<const char*>(&v), 4); }

// A one-node, one-primitive GLB of the mesh, positions turned into glTF's y-up axes (x, z, -y)
// so that the reader's T_model_gltf brings them back.
void write_glb(const std::string& path, const Mesh& m) {
  std::string bin;
  for (const auto& v : m.vertices) {
    const float p[3] = {v.x(), v.z(), -v.y()};
    bin.append(reinterpret_cast<const char*>(p), sizeof p);
  }
  const std::size_t index_at = bin.size();
  for (const auto& t : m.triangles)
    for (const auto i : t) put32(bin, i);
  const std::string n = std::to_string(m.vertices.size()), c = std::to_string(3 * m.triangles.size());
  std::string json = R"({"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],)"
                     R"("meshes":[{"primitives":[{"attributes":{"POSITION":0},"indices":1}]}],)"
                     R"("accessors":[{"bufferView":0,"componentType":5126,"count":)" + n + R"(,"type":"VEC3"},)"
                     R"({"bufferView":1,"componentType":5125,"count":)" + c + R"(,"type":"SCALAR"}],)"
                     R"("bufferViews":[{"buffer":0,"byteOffset":0,"byteLength":)" + std::to_string(index_at) + "},"
                     R"({"buffer":0,"byteOffset":)" + std::to_string(index_at) + R"(,"byteLength":)" +
                     std::to_string(bin.size() - index_at) + "}],"
                     R"("buffers":[{"byteLength":)" + std::to_string(bin.size()) + "}]}";
  json.append((4 - json.size() % 4) % 4, ' ');
  std::string out = "glTF";
  put32(out, 2);
  put32(out, static_cast<std::uint32_t>(12 + 8 + json.size() + 8 + bin.size()));
  put32(out, static_cast<std::uint32_t>(json.size()));
  put32(out, 0x4E4F534A);
  out += json;
  put32(out, static_cast<std::uint32_t>(bin.size()));
  put32(out, 0x004E4942);
  out += bin;
  std::ofstream(path, std::ios::binary) << out;
}

double max_difference(const Mesh& a, const Mesh& b) {
  if (a.vertices.size() != b.vertices.size() || a.triangles != b.triangles) return -1;
  double d = 0;
  for (std::size_t k = 0; k < a.vertices.size(); ++k) d = std::max(d, static_cast<double>((a.vertices[k] - b.vertices[k]).cwiseAbs().maxCoeff()));
  return d;
}

template <typename F>
std::vector<double> time_runs(int runs, F&& f) {
  std::vector<double> ms;
  for (int r = 0; r < runs; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return ms;
}

}  // namespace

int main(int argc, char** argv) {
  skyshade::runtime::PagodaOptions po;
  po.subdivision = argc > 1 ? std::atoi(argv[1]) : 32;
  const int runs = argc > 2 ? std::max(1, std::atoi(argv[2])) : 5;
  const std::string dir = argc > 3 ? argv[3] : "/tmp";
  const Mesh mesh = skyshade::runtime::procedural_pagoda(po);
  const std::string obj = dir + "/bench_model_load.obj", glb = dir + "/bench_model_load.glb";
  skyshade::runtime::write_obj(obj, mesh);
  write_glb(glb, mesh);
  std::printf("mesh: %zu triangles, %zu vertices; %d runs each\n", mesh.triangles.size(), mesh.vertices.size(), runs);
  std::printf("%-26s %10s %10s %10s %12s %14s\n", "reader", "file MB", "median ms", "range ms", "M tri/s", "max |dv| m");
  Mesh back;
  const auto report = [&](const char* name, const std::string& path, const std::vector<double>& ms) {
    std::ifstream f(path, std::ios::binary | std::ios::ate);
    const double mb = static_cast<double>(f.tellg()) / 1e6;
    const double med = ms[ms.size() / 2];
    std::printf("%-26s %10.1f %10.1f %4.0f-%-5.0f %12.2f %14.3g\n", name, mb, med, ms.front(), ms.back(),
                static_cast<double>(mesh.triangles.size()) / med / 1e3, max_difference(mesh, back));
  };
  report("OBJ (own reader)", obj, time_runs(runs, [&] { back = skyshade::runtime::read_obj(obj); }));
  report("GLB (tinygltf + checks)", glb, time_runs(runs, [&] { back = skyshade::runtime::read_gltf(glb); }));
  std::remove(obj.c_str());
  std::remove(glb.c_str());
  return 0;
}
