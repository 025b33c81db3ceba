#include "skyshade/runtime/ray_caster.hpp"

#include <embree3/rtcore.h>
#include <pmmintrin.h>
#include <xmmintrin.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>

#include "skyshade/error.hpp"

namespace skyshade::runtime {

void set_flush_denormals() {
  _MM_SET_FLUSH_ZERO_MODE(_MM_FLUSH_ZERO_ON);
  _MM_SET_DENORMALS_ZERO_MODE(_MM_DENORMALS_ZERO_ON);
}

namespace {
struct DeviceDeleter {
  void operator()(RTCDeviceTy* d) const { rtcReleaseDevice(d); }
};
struct SceneDeleter {
  void operator()(RTCSceneTy* s) const { rtcReleaseScene(s); }
};
using DevicePtr = std::unique_ptr<RTCDeviceTy, DeviceDeleter>;
using ScenePtr = std::unique_ptr<RTCSceneTy, SceneDeleter>;

std::string device_error(RTCDevice d) {
  switch (rtcGetDeviceError(d)) {
    case RTC_ERROR_NONE: return "no error";
    case RTC_ERROR_INVALID_ARGUMENT: return "invalid argument";
    case RTC_ERROR_INVALID_OPERATION: return "invalid operation";
    case RTC_ERROR_OUT_OF_MEMORY: return "out of memory";
    case RTC_ERROR_UNSUPPORTED_CPU: return "unsupported CPU";
    case RTC_ERROR_CANCELLED: return "cancelled";
    default: return "unknown error";
  }
}
}  // namespace

struct RayCaster::Impl {
  DevicePtr device;
  ScenePtr scene;
  std::size_t triangles = 0;
  double offset_m = 1e-6;
};

RayCaster::RayCaster(const Mesh& mesh) : impl_(std::make_unique<Impl>()) {
  // Embree's own threads are not used for queries; "threads=1" keeps its builder from
  // competing with ours on a small machine.
  impl_->device.reset(rtcNewDevice("threads=1"));
  if (!impl_->device) throw Error("Embree: rtcNewDevice failed (" + device_error(nullptr) + ")");
  impl_->scene.reset(rtcNewScene(impl_->device.get()));
  if (!impl_->scene) throw Error("Embree: rtcNewScene failed (" + device_error(impl_->device.get()) + ")");
  rtcSetSceneBuildQuality(impl_->scene.get(), RTC_BUILD_QUALITY_HIGH);
  rtcSetSceneFlags(impl_->scene.get(), RTC_SCENE_FLAG_ROBUST);  // no leaks through shared edges
  Eigen::Vector3d lo, hi;
  mesh.bounds(lo, hi);
  for (const auto& t : mesh.triangles)
    for (const auto i : t)
      if (i >= mesh.vertices.size()) throw InvalidArgument("mesh triangle index " + std::to_string(i) + " out of range");
  if (!mesh.empty()) {
    if (!lo.allFinite() || !hi.allFinite()) throw InvalidArgument("mesh has non-finite vertices");
    RTCGeometry g = rtcNewGeometry(impl_->device.get(), RTC_GEOMETRY_TYPE_TRIANGLE);
    if (!g) throw Error("Embree: rtcNewGeometry failed (" + device_error(impl_->device.get()) + ")");
    // Embree reads 16 bytes past the last vertex with SSE loads: pad the buffer by one.
    auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                                          3 * sizeof(float), mesh.vertices.size() + 1));
    auto* ix = static_cast<unsigned*>(rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                                              3 * sizeof(unsigned), mesh.triangles.size()));
    if (!v || !ix) {
      rtcReleaseGeometry(g);
      throw Error("Embree: buffer allocation failed (" + device_error(impl_->device.get()) + ")");
    }
    for (std::size_t k = 0; k < mesh.vertices.size(); ++k)
      std::memcpy(v + 3 * k, mesh.vertices[k].data(), 3 * sizeof(float));
    std::memset(v + 3 * mesh.vertices.size(), 0, 3 * sizeof(float));
    for (std::size_t k = 0; k < mesh.triangles.size(); ++k)
      for (int c = 0; c < 3; ++c) ix[3 * k + c] = mesh.triangles[k][c];
    rtcCommitGeometry(g);
    rtcAttachGeometry(impl_->scene.get(), g);
    rtcReleaseGeometry(g);  // the scene holds it now
    impl_->triangles = mesh.triangles.size();
    const double scale = std::max((hi - lo).norm(), std::max(lo.cwiseAbs().maxCoeff(), hi.cwiseAbs().maxCoeff()));
    impl_->offset_m = std::max(1e-6, scale * std::ldexp(1.0, -17));
  }
  rtcCommitScene(impl_->scene.get());
  if (rtcGetDeviceError(impl_->device.get()) != RTC_ERROR_NONE)
    throw Error("Embree: scene build failed (" + device_error(impl_->device.get()) + ")");
}

RayCaster::~RayCaster() = default;
RayCaster::RayCaster(RayCaster&&) noexcept = default;
RayCaster& RayCaster::operator=(RayCaster&&) noexcept = default;

bool RayCaster::empty() const { return impl_->triangles == 0; }
std::size_t RayCaster::triangles() const { return impl_->triangles; }
double RayCaster::ray_offset_m() const { return impl_->offset_m; }

bool RayCaster::occluded(const Eigen::Vector3f& o, const Eigen::Vector3f& d, float tnear, float tfar) const {
  if (impl_->triangles == 0) return false;
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRay r{};
  r.org_x = o.x(), r.org_y = o.y(), r.org_z = o.z();
  r.dir_x = d.x(), r.dir_y = d.y(), r.dir_z = d.z();
  r.tnear = tnear, r.tfar = tfar, r.mask = 0xFFFFFFFFu, r.flags = 0, r.time = 0;
  rtcOccluded1(impl_->scene.get(), &ctx, &r);
  return r.tfar < 0;  // Embree sets tfar = -inf on a hit
}

void RayCaster::occluded_batch(std::size_t n, const float* ox, const float* oy, const float* oz, const float* dx,
                               const float* dy, const float* dz, float tnear, std::uint8_t* hit) const {
  if (impl_->triangles == 0) {
    std::fill(hit, hit + n, std::uint8_t{0});
    return;
  }
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;  // callers pass neighbouring, near-parallel rays
  alignas(64) RTCRay16 r;
  alignas(64) int valid[16];
  for (std::size_t b = 0; b < n; b += 16) {
    const std::size_t m = std::min<std::size_t>(16, n - b);
    for (std::size_t k = 0; k < 16; ++k) {
      const std::size_t s = b + std::min(k, m - 1);
      valid[k] = k < m ? -1 : 0;
      r.org_x[k] = ox[s], r.org_y[k] = oy[s], r.org_z[k] = oz[s];
      r.dir_x[k] = dx[s], r.dir_y[k] = dy[s], r.dir_z[k] = dz[s];
      r.tnear[k] = tnear, r.tfar[k] = std::numeric_limits<float>::infinity();
      r.mask[k] = 0xFFFFFFFFu, r.time[k] = 0, r.id[k] = 0, r.flags[k] = 0;
    }
    rtcOccluded16(valid, impl_->scene.get(), &ctx, &r);
    for (std::size_t k = 0; k < m; ++k) hit[b + k] = r.tfar[k] < 0 ? 1 : 0;
  }
}

}  // namespace skyshade::runtime
