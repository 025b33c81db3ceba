#include "skyshade/runtime/compositor.hpp"

#define GL_GLEXT_PROTOTYPES 1
#include <GL/glcorearb.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <numbers>
#include <string>

#include <Eigen/Dense>

#include "skyshade/base/parallel.hpp"
#include "skyshade/error.hpp"
#include "skyshade/ignore_leaks.hpp"
#include "skyshade/runtime/egl_context.hpp"
#include "gl_handles.hpp"

namespace {
// Mesa llvmpipe's JIT keeps a few bytes per compiled shader variant that it never frees (frames
// in "<unknown module>", not skyshade's): under LeakSanitizer, what the GL driver allocates in
// the compositor's calls is not reported, so every program that composites (the CLI included)
// can run under the sanitizer. Everything else is still checked.
using IgnoreDriverLeaks = skyshade::IgnoreLeaksInScope;
}  // namespace

namespace skyshade::runtime {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

void check_gl(const char* what) {
  const GLenum e = glGetError();
  if (e != GL_NO_ERROR) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "OpenGL error 0x%04X after %s", e, what);
    throw Error(buf);
  }
}

gl::Shader compile(GLenum type, const char* src) {
  gl::Shader s = gl::create_shader(type);
  glShaderSource(s.get(), 1, &src, nullptr);
  glCompileShader(s.get());
  GLint ok = 0;
  glGetShaderiv(s.get(), GL_COMPILE_STATUS, &ok);
  if (!ok) {
    char log[2048] = {0};
    glGetShaderInfoLog(s.get(), sizeof log, nullptr, log);
    throw Error(std::string("OpenGL: shader does not compile: ") + log);
  }
  return s;
}

gl::Program link(const char* vs, const char* fs) {
  gl::Program p;
  {
    // The shaders go once linked (the program keeps what it needs).
    const gl::Shader v = compile(GL_VERTEX_SHADER, vs);
    const gl::Shader f = compile(GL_FRAGMENT_SHADER, fs);
    p = gl::create_program();
    glAttachShader(p.get(), v.get());
    glAttachShader(p.get(), f.get());
    glLinkProgram(p.get());
  }
  GLint ok = 0;
  glGetProgramiv(p.get(), GL_LINK_STATUS, &ok);
  if (!ok) {
    char log[2048] = {0};
    glGetProgramInfoLog(p.get(), sizeof log, nullptr, log);
    throw Error(std::string("OpenGL: program does not link: ") + log);
  }
  return p;
}

constexpr const char* kSceneVs = R"(#version 330 core
layout(location = 0) in vec3 p_enu;
layout(location = 1) in vec3 attr;
uniform mat4 M;
out vec3 v_attr;
void main() { gl_Position = M * vec4(p_enu, 1.0); v_attr = attr; }
)";
constexpr const char* kPlaneFs = R"(#version 330 core
in vec3 v_attr;
uniform sampler2D alpha;
out vec4 o;
void main() { o = vec4(texture(alpha, v_attr.xy).rgb, 1.0); }
)";
constexpr const char* kModelFs = R"(#version 330 core
in vec3 v_attr;
out vec4 o;
void main() { o = vec4(v_attr, 1.0); }
)";
constexpr const char* kWarpVs = R"(#version 330 core
void main() {
  vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(2.0 * p - 1.0, 0.0, 1.0);
}
)";
constexpr const char* kWarpFs = R"(#version 330 core
uniform sampler2D lut;
uniform sampler2D background;
uniform sampler2D planes;
uniform sampler2D model;
uniform int srgb;
out vec4 o;
vec3 to_linear(vec3 c) { return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), c)); }
vec3 to_srgb(vec3 c) { return mix(c * 12.92, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), c)); }
void main() {
  // No branches: llvmpipe runs every lane of a SIMD block through both sides anyway.
  ivec2 px = ivec2(gl_FragCoord.xy);
  vec3 b = texelFetch(background, px, 0).rgb;
  vec2 st = texelFetch(lut, px, 0).rg;
  float inside = step(0.0, st.x);
  vec3 a = clamp(texture(planes, st).rgb, 0.0, 1.0) * inside;
  vec4 m = clamp(texture(model, st), 0.0, 1.0) * inside;
  vec3 bl = srgb == 1 ? to_linear(b) : b;
  vec3 c = clamp(bl * (1.0 - a) * (1.0 - m.a) + m.rgb, 0.0, 1.0);
  o = vec4(srgb == 1 ? to_srgb(c) : c, 1.0);
}
)";

void set_texture_params(GLenum filter) {
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, static_cast<GLint>(filter));
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, static_cast<GLint>(filter));
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
}

float clamp01(float v) { return std::isfinite(v) ? std::clamp(v, 0.0f, 1.0f) : 0.0f; }

}  // namespace

void CompositorOptions::validate() const {
  if (!(supersample >= 0.25 && supersample <= 8))
    throw InvalidArgument("compositor supersample must be in [0.25, 8], got " + format_value(supersample));
  if (!(max_half_angle_deg > 1 && max_half_angle_deg < 89))
    throw InvalidArgument("compositor max_half_angle_deg must be in (1, 89), got " + format_value(max_half_angle_deg));
  if (max_pinhole_px < 16 || max_pinhole_px > 16384)
    throw InvalidArgument("compositor max_pinhole_px must be in [16, 16384], got " + std::to_string(max_pinhole_px));
  if (!(near_m > 0 && far_m > near_m && std::isfinite(far_m)))
    throw InvalidArgument("compositor needs 0 < near_m < far_m, got " + format_value(near_m) + ", " + format_value(far_m));
}

struct Compositor::Impl {
  EglContext egl;
  CompositorOptions options;
  int width = 0, height = 0;
  PinholeCamera pin;
  std::size_t outside = 0;
  // GL objects, deleted by their handles with the context current (see ~Impl).
  struct GlObjects {
    gl::Program scene_program, model_program, warp_program;
    gl::Texture lut_tex, background_tex, planes_tex, model_tex, out_tex;
    gl::Framebuffer pin_fbo, out_fbo;
    gl::Renderbuffer pin_depth;
    gl::VertexArray empty_vao, model_vao;
    gl::Buffer model_pos_vbo, model_col_vbo;
  };
  struct Plane {
    ShadowPlane plane;
    gl::VertexArray vao;
    gl::Buffer vbo;
    gl::Texture tex;
  };
  GlObjects globj;
  GLsizei model_vertices = 0;
  std::vector<Plane> planes;
  double pending_upload_ms = 0;
  // The CPU warp: per output pixel the pinhole texel left of and above its sample point (-1:
  // outside the pinhole) and the bilinear fractions; the two pinhole images read back.
  bool cpu_warp = false;
  std::vector<std::int32_t> tap;
  std::vector<float> frac_x, frac_y;
  std::vector<std::uint32_t> pin_planes;  // RGB10_A2: R in bits 0-9, G 10-19, B 20-29
  std::vector<std::uint8_t> pin_model;     // RGBA8, RGB sRGB-encoded
  std::array<float, 256> srgb_to_linear{};
  std::vector<std::uint8_t> linear_to_srgb;  // 4097 entries over [0, 1]
  void warp_on_cpu(const RgbImage& bg, RgbImage& out) const;

  explicit Impl(EglContext e) : egl(std::move(e)) {}
  // The context current for the handles, which go after this body (and before egl).
  ~Impl() {
    try {
      egl.make_current();
    } catch (...) {
      abandon_gl_objects();  // the context is gone; so are its objects
    }
  }
  Impl(const Impl&) = delete;
  Impl& operator=(const Impl&) = delete;
  void abandon_gl_objects() {
    for (auto& p : planes) {
      p.vao.release();
      p.vbo.release();
      p.tex.release();
    }
    for (gl::Program* h : {&globj.scene_program, &globj.model_program, &globj.warp_program}) h->release();
    for (gl::Texture* h : {&globj.lut_tex, &globj.background_tex, &globj.planes_tex, &globj.model_tex, &globj.out_tex})
      h->release();
    globj.pin_fbo.release();
    globj.out_fbo.release();
    globj.pin_depth.release();
    globj.empty_vao.release();
    globj.model_vao.release();
    globj.model_pos_vbo.release();
    globj.model_col_vbo.release();
  }

  void build_lut(const calib::CameraModel& hmd);
  void build_gl();
};

void Compositor::Impl::build_lut(const calib::CameraModel& hmd) {
  const std::size_t n = static_cast<std::size_t>(width) * static_cast<std::size_t>(height);
  std::vector<double> q(2 * n), v(3 * n);
  std::vector<calib::PointStatus> status(n);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) {
      const std::size_t k = static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x);
      q[2 * k] = x, q[2 * k + 1] = y;
    }
  hmd.unproject(q.data(), n, v.data(), status.data());
  // The lens's focal length at the image centre, from two neighbouring unprojections.
  const double c[4] = {0.5 * (width - 1), 0.5 * (height - 1), 0.5 * (width - 1) + 1, 0.5 * (height - 1)};
  double vc[6];
  calib::PointStatus sc[2];
  hmd.unproject(c, 2, vc, sc);
  if (!calib::has_value(sc[0]) || !calib::has_value(sc[1]))
    throw InvalidArgument("compositor: the HMD model cannot unproject its own image centre");
  const double dot = vc[0] * vc[3] + vc[1] * vc[4] + vc[2] * vc[5];
  const double f_centre = 1.0 / std::max(1e-12, std::acos(std::clamp(dot, -1.0, 1.0)));
  const double max_tan = std::tan(options.max_half_angle_deg * std::numbers::pi / 180);
  double tx0 = 1e300, tx1 = -1e300, ty0 = 1e300, ty1 = -1e300;
  std::vector<bool> inside(n, false);
  for (std::size_t k = 0; k < n; ++k) {
    const double x = v[3 * k], y = v[3 * k + 1], z = v[3 * k + 2];
    if (!calib::has_value(status[k]) || !(z > 0)) continue;
    const double tx = x / z, ty = y / z;
    if (std::hypot(tx, ty) > max_tan) continue;
    inside[k] = true;
    tx0 = std::min(tx0, tx), tx1 = std::max(tx1, tx), ty0 = std::min(ty0, ty), ty1 = std::max(ty1, ty);
  }
  if (tx0 > tx1) throw InvalidArgument("compositor: no pixel of the HMD model sees in front of the camera");
  double f = options.supersample * f_centre;
  const double span = std::max(tx1 - tx0, ty1 - ty0);
  f = std::min(f, (options.max_pinhole_px - 2) / std::max(span, 1e-9));
  pin.f_px = f;
  pin.width_px = static_cast<int>(std::ceil(f * (tx1 - tx0))) + 2;
  pin.height_px = static_cast<int>(std::ceil(f * (ty1 - ty0))) + 2;
  pin.cx_px = 0.5 - f * tx0;
  pin.cy_px = 0.5 - f * ty0;
  std::vector<float> lut(2 * n, -1.0f);
  outside = 0;
  for (std::size_t k = 0; k < n; ++k) {
    if (!inside[k]) {
      ++outside;
      continue;
    }
    const double u = f * v[3 * k] / v[3 * k + 2] + pin.cx_px, w = f * v[3 * k + 1] / v[3 * k + 2] + pin.cy_px;
    lut[2 * k] = static_cast<float>((u + 0.5) / pin.width_px);
    lut[2 * k + 1] = static_cast<float>((w + 0.5) / pin.height_px);
  }
  // The same sample points for the CPU warp, as GL's bilinear filter with edge clamping takes
  // them: texel i's centre is pinhole pixel i.
  tap.assign(n, -1);
  frac_x.assign(n, 0.f);
  frac_y.assign(n, 0.f);
  for (std::size_t k = 0; k < n; ++k) {
    if (!inside[k]) continue;
    const double u = f * v[3 * k] / v[3 * k + 2] + pin.cx_px, w = f * v[3 * k + 1] / v[3 * k + 2] + pin.cy_px;
    const double uc = std::clamp(u, 0.0, pin.width_px - 1.0), wc = std::clamp(w, 0.0, pin.height_px - 1.0);
    const int x0 = std::min(static_cast<int>(uc), pin.width_px - 2), y0 = std::min(static_cast<int>(wc), pin.height_px - 2);
    tap[k] = y0 * pin.width_px + x0;
    frac_x[k] = static_cast<float>(uc - x0);
    frac_y[k] = static_cast<float>(wc - y0);
  }
  for (int i = 0; i < 256; ++i) {
    const double e = i / 255.0;
    srgb_to_linear[static_cast<std::size_t>(i)] = static_cast<float>(e <= 0.04045 ? e / 12.92 : std::pow((e + 0.055) / 1.055, 2.4));
  }
  linear_to_srgb.resize(4097);
  for (int i = 0; i <= 4096; ++i) {
    const double l = i / 4096.0;
    const double enc = l <= 0.0031308 ? 12.92 * l : 1.055 * std::pow(l, 1 / 2.4) - 0.055;
    linear_to_srgb[static_cast<std::size_t>(i)] = static_cast<std::uint8_t>(std::lround(std::clamp(enc, 0.0, 1.0) * 255));
  }
  globj.lut_tex = gl::gen_texture();
  glBindTexture(GL_TEXTURE_2D, globj.lut_tex.get());
  set_texture_params(GL_NEAREST);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 4);
  glTexImage2D(GL_TEXTURE_2D, 0, GL_RG32F, width, height, 0, GL_RG, GL_FLOAT, lut.data());
  check_gl("the lookup upload");
}

void Compositor::Impl::build_gl() {
  GlObjects& g = globj;
  g.scene_program = link(kSceneVs, kPlaneFs);
  g.model_program = link(kSceneVs, kModelFs);
  g.warp_program = link(kWarpVs, kWarpFs);
  const auto make_target = [](gl::Texture& tex, GLenum internal, int w, int h, GLenum filter) {
    tex = gl::gen_texture();
    glBindTexture(GL_TEXTURE_2D, tex.get());
    set_texture_params(filter);
    glTexImage2D(GL_TEXTURE_2D, 0, static_cast<GLint>(internal), w, h, 0, GL_RGBA, GL_FLOAT, nullptr);
  };
  // 32-bit texels: alpha in 10 bits a channel (steps of 1/1023, a quarter of the 8-bit output's
  // step); the model's colour 8-bit sRGB-encoded (GL_FRAMEBUFFER_SRGB on its pass) so dark
  // shading does not band. Half-float targets cost llvmpipe twice the time to sample and read.
  make_target(g.planes_tex, GL_RGB10_A2, pin.width_px, pin.height_px, GL_LINEAR);
  make_target(g.model_tex, GL_SRGB8_ALPHA8, pin.width_px, pin.height_px, GL_LINEAR);
  make_target(g.out_tex, GL_RGBA8, width, height, GL_NEAREST);
  g.background_tex = gl::gen_texture();
  glBindTexture(GL_TEXTURE_2D, g.background_tex.get());
  set_texture_params(GL_NEAREST);
  // Allocated once; each frame replaces its texels (a new allocation per frame costs more).
  glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, width, height, 0, GL_RGBA, GL_UNSIGNED_BYTE, nullptr);
  g.pin_depth = gl::gen_renderbuffer();
  glBindRenderbuffer(GL_RENDERBUFFER, g.pin_depth.get());
  glRenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH_COMPONENT32F, pin.width_px, pin.height_px);
  g.pin_fbo = gl::gen_framebuffer();
  glBindFramebuffer(GL_FRAMEBUFFER, g.pin_fbo.get());
  glFramebufferTexture2D(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_TEXTURE_2D, g.planes_tex.get(), 0);
  glFramebufferTexture2D(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT1, GL_TEXTURE_2D, g.model_tex.get(), 0);
  glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, g.pin_depth.get());
  if (glCheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
    throw Error("OpenGL: the pinhole framebuffer is incomplete");
  g.out_fbo = gl::gen_framebuffer();
  glBindFramebuffer(GL_FRAMEBUFFER, g.out_fbo.get());
  glFramebufferTexture2D(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_TEXTURE_2D, g.out_tex.get(), 0);
  if (glCheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
    throw Error("OpenGL: the output framebuffer is incomplete");
  glBindFramebuffer(GL_FRAMEBUFFER, 0);
  g.empty_vao = gl::gen_vertex_array();
  g.model_vao = gl::gen_vertex_array();
  g.model_pos_vbo = gl::gen_buffer();
  g.model_col_vbo = gl::gen_buffer();
  glBindVertexArray(g.model_vao.get());
  glBindBuffer(GL_ARRAY_BUFFER, g.model_pos_vbo.get());
  glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, 0, nullptr);
  glEnableVertexAttribArray(0);
  glBindBuffer(GL_ARRAY_BUFFER, g.model_col_vbo.get());
  glVertexAttribPointer(1, 3, GL_FLOAT, GL_FALSE, 0, nullptr);
  glEnableVertexAttribArray(1);
  glBindVertexArray(0);
  check_gl("the compositor's setup");
}

Compositor::Compositor(const calib::CameraModel& hmd, const CompositorOptions& options) {
  const IgnoreDriverLeaks ignore_driver_leaks;
  options.validate();
  if (hmd.width_px() < 1 || hmd.height_px() < 1 || hmd.width_px() > 8192 || hmd.height_px() > 8192)
    throw InvalidArgument("compositor: HMD imager " + std::to_string(hmd.width_px()) + "x" +
                          std::to_string(hmd.height_px()) + " is outside 1..8192 px a side");
  impl_ = std::make_unique<Impl>(EglContext::create());
  impl_->options = options;
  impl_->width = hmd.width_px();
  impl_->height = hmd.height_px();
  impl_->build_lut(hmd);
  impl_->build_gl();
  const std::string r = impl_->egl.gl_renderer();
  const bool software = r.find("llvmpipe") != std::string::npos || r.find("softpipe") != std::string::npos ||
                        r.find("swrast") != std::string::npos;
  impl_->cpu_warp = options.warp == WarpOn::kCpu || (options.warp == WarpOn::kAutomatic && software);
  if (impl_->cpu_warp) {
    impl_->pin_planes.resize(static_cast<std::size_t>(impl_->pin.width_px) * static_cast<std::size_t>(impl_->pin.height_px));
    impl_->pin_model.resize(impl_->pin_planes.size() * 4);
  }
}

bool Compositor::warps_on_cpu() const { return impl_->cpu_warp; }

void Compositor::Impl::warp_on_cpu(const RgbImage& bg, RgbImage& out) const {
  const std::size_t pw = static_cast<std::size_t>(pin.width_px);
  const float* dec = srgb_to_linear.data();
  const bool encoded = options.srgb;
  auto rows = [&](int y0, int y1) {
    for (int y = y0; y < y1; ++y) {
      const std::size_t row = static_cast<std::size_t>(y) * static_cast<std::size_t>(width);
      for (std::size_t k = row; k < row + static_cast<std::size_t>(width); ++k) {
        const std::uint8_t* b = &bg.rgb[3 * k];
        std::uint8_t* o = &out.rgb[3 * k];
        const std::int32_t t = tap[k];
        if (t < 0) {
          o[0] = b[0], o[1] = b[1], o[2] = b[2];
          continue;
        }
        const std::size_t j00 = static_cast<std::size_t>(t), j01 = j00 + 1, j10 = j00 + pw, j11 = j10 + 1;
        const std::size_t i00 = 4 * j00, i01 = 4 * j01, i10 = 4 * j10, i11 = 4 * j11;
        const std::uint32_t* P = pin_planes.data();
        const std::uint8_t* M = pin_model.data();
        // Nothing there (no shadow: alpha RGB 0; no model: all 0): the background as it is.
        std::uint32_t m4[4];
        std::memcpy(&m4[0], M + i00, 8), std::memcpy(&m4[2], M + i10, 8);
        const std::uint32_t rgb10 = 0x3fffffffu;
        if ((((P[j00] | P[j01] | P[j10] | P[j11]) & rgb10) | m4[0] | m4[1] | m4[2] | m4[3]) == 0) {
          o[0] = b[0], o[1] = b[1], o[2] = b[2];
          continue;
        }
        const float fx = frac_x[k], fy = frac_y[k];
        const float w00 = (1 - fx) * (1 - fy), w01 = fx * (1 - fy), w10 = (1 - fx) * fy, w11 = fx * fy;
        if ((m4[0] | m4[1] | m4[2] | m4[3]) == 0) {
          // Shadow only (most of an overcast sky's pixels): no model terms.
          for (std::size_t c = 0; c < 3; ++c) {
            const unsigned shift = static_cast<unsigned>(10 * c);
            const float a = (w00 * static_cast<float>((P[j00] >> shift) & 0x3ffu) + w01 * static_cast<float>((P[j01] >> shift) & 0x3ffu) +
                             w10 * static_cast<float>((P[j10] >> shift) & 0x3ffu) + w11 * static_cast<float>((P[j11] >> shift) & 0x3ffu)) *
                            (1.f / 1023);
            const float v = std::clamp((encoded ? dec[b[c]] : b[c] * (1.f / 255)) * (1 - a), 0.f, 1.f);
            o[c] = encoded ? linear_to_srgb[static_cast<std::size_t>(v * 4096 + 0.5f)] : static_cast<std::uint8_t>(v * 255 + 0.5f);
          }
          continue;
        }
        const float cover = (w00 * M[i00 + 3] + w01 * M[i01 + 3] + w10 * M[i10 + 3] + w11 * M[i11 + 3]) * (1.f / 255);
        for (std::size_t c = 0; c < 3; ++c) {
          const unsigned shift = static_cast<unsigned>(10 * c);
          const float a = (w00 * static_cast<float>((P[j00] >> shift) & 0x3ffu) + w01 * static_cast<float>((P[j01] >> shift) & 0x3ffu) +
                           w10 * static_cast<float>((P[j10] >> shift) & 0x3ffu) + w11 * static_cast<float>((P[j11] >> shift) & 0x3ffu)) *
                          (1.f / 1023);
          const float m = w00 * dec[M[i00 + c]] + w01 * dec[M[i01 + c]] + w10 * dec[M[i10 + c]] + w11 * dec[M[i11 + c]];
          const float bl = encoded ? dec[b[c]] : b[c] * (1.f / 255);
          const float v = std::clamp(bl * (1 - a) * (1 - cover) + m, 0.f, 1.f);
          o[c] = encoded ? linear_to_srgb[static_cast<std::size_t>(v * 4096 + 0.5f)]
                         : static_cast<std::uint8_t>(v * 255 + 0.5f);
        }
      }
    }
  };
  // Two halves: this thread and one more (the machine the project is built for has 2 cores).
  // Each pixel is written by one half alone, so the image is the same on any schedule.
  const int mid = height / 2;
  parallel_for(2, 2, [&](std::size_t half) { half == 0 ? rows(0, mid) : rows(mid, height); });
}

Compositor::~Compositor() = default;
Compositor::Compositor(Compositor&&) noexcept = default;
Compositor& Compositor::operator=(Compositor&&) noexcept = default;

const PinholeCamera& Compositor::pinhole() const { return impl_->pin; }
std::size_t Compositor::pixels_outside_pinhole() const { return impl_->outside; }
std::string Compositor::gl_renderer() const { return impl_->egl.gl_renderer(); }

void Compositor::set_model(const std::vector<Eigen::Vector3f>& positions) {
  const IgnoreDriverLeaks ignore_driver_leaks;
  if (positions.size() % 3 != 0)
    throw InvalidArgument("compositor model: " + std::to_string(positions.size()) + " corners is not 3 per triangle");
  if (positions.size() > 3u * 50000000u) throw InvalidArgument("compositor model: too many triangles");
  impl_->egl.make_current();
  const auto t0 = Clock::now();
  std::vector<Eigen::Vector3f> p(positions);
  for (auto& v : p)
    if (!v.allFinite()) v.setZero();  // a NaN corner degenerates its triangle, not the frame
  glBindBuffer(GL_ARRAY_BUFFER, impl_->globj.model_pos_vbo.get());
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(p.size() * sizeof(Eigen::Vector3f)), p.data(), GL_STATIC_DRAW);
  std::vector<Eigen::Vector3f> zero(p.size(), Eigen::Vector3f::Zero());
  glBindBuffer(GL_ARRAY_BUFFER, impl_->globj.model_col_vbo.get());
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(zero.size() * sizeof(Eigen::Vector3f)), zero.data(),
               GL_DYNAMIC_DRAW);
  impl_->model_vertices = static_cast<GLsizei>(p.size());
  check_gl("the model upload");
  impl_->pending_upload_ms += ms_since(t0);
}

void Compositor::set_model_colours(const std::vector<Eigen::Vector3f>& colours) {
  const IgnoreDriverLeaks ignore_driver_leaks;
  if (static_cast<GLsizei>(colours.size()) != impl_->model_vertices)
    throw InvalidArgument("compositor model colours: " + std::to_string(colours.size()) + " for " +
                          std::to_string(impl_->model_vertices) + " corners");
  impl_->egl.make_current();
  const auto t0 = Clock::now();
  std::vector<Eigen::Vector3f> c(colours.size());
  for (std::size_t k = 0; k < c.size(); ++k)
    c[k] = {clamp01(colours[k].x()), clamp01(colours[k].y()), clamp01(colours[k].z())};
  glBindBuffer(GL_ARRAY_BUFFER, impl_->globj.model_col_vbo.get());
  glBufferSubData(GL_ARRAY_BUFFER, 0, static_cast<GLsizeiptr>(c.size() * sizeof(Eigen::Vector3f)), c.data());
  check_gl("the model colours upload");
  impl_->pending_upload_ms += ms_since(t0);
}

void Compositor::set_planes(const std::vector<ShadowPlane>& planes) {
  const IgnoreDriverLeaks ignore_driver_leaks;
  for (const auto& p : planes) p.validate();
  impl_->egl.make_current();
  impl_->planes.clear();
  for (const auto& sp : planes) {
    Impl::Plane p;
    p.plane = sp;
    // The quad spans whole texels (columns x texel), so texel (c, r) is where the bake put it.
    const Eigen::Vector3d U = sp.u_axis * (sp.columns() * sp.texel_m), V = sp.v_axis * (sp.rows() * sp.texel_m);
    const Eigen::Vector3d o = sp.origin_enu;
    const Eigen::Vector3d corner[4] = {o, o + U, o + U + V, o + V};
    const float st[4][2] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
    const int order[6] = {0, 1, 2, 0, 2, 3};
    std::vector<float> data;
    for (const int k : order) {
      for (int c = 0; c < 3; ++c) data.push_back(static_cast<float>(corner[k][c]));
      data.push_back(st[k][0]), data.push_back(st[k][1]), data.push_back(0);
    }
    p.vao = gl::gen_vertex_array();
    p.vbo = gl::gen_buffer();
    glBindVertexArray(p.vao.get());
    glBindBuffer(GL_ARRAY_BUFFER, p.vbo.get());
    glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(data.size() * sizeof(float)), data.data(), GL_STATIC_DRAW);
    glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, 6 * sizeof(float), nullptr);
    glEnableVertexAttribArray(0);
    glVertexAttribPointer(1, 3, GL_FLOAT, GL_FALSE, 6 * sizeof(float),
                          reinterpret_cast<const void*>(3 * sizeof(float)));  // NOLINT: GL's offset
    glEnableVertexAttribArray(1);
    glBindVertexArray(0);
    p.tex = gl::gen_texture();
    glBindTexture(GL_TEXTURE_2D, p.tex.get());
    set_texture_params(GL_LINEAR);
    // alpha as the recombiner makes it (unorm16, PlaneImage): uploaded as is, no conversion.
    std::vector<std::uint16_t> zero(static_cast<std::size_t>(sp.columns()) * static_cast<std::size_t>(sp.rows()) * 3, 0);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 2);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGB16, sp.columns(), sp.rows(), 0, GL_RGB, GL_UNSIGNED_SHORT, zero.data());
    impl_->planes.push_back(std::move(p));
  }
  check_gl("the planes' setup");
}

void Compositor::set_plane_alpha(std::size_t j, const PlaneImage& alpha) {
  const IgnoreDriverLeaks ignore_driver_leaks;
  if (j >= impl_->planes.size())
    throw InvalidArgument("compositor: plane " + std::to_string(j) + " of " + std::to_string(impl_->planes.size()));
  const ShadowPlane& sp = impl_->planes[j].plane;
  if (alpha.columns != sp.columns() || alpha.rows != sp.rows() ||
      alpha.alpha_unorm16.size() != static_cast<std::size_t>(sp.columns()) * static_cast<std::size_t>(sp.rows()) * 3)
    throw InvalidArgument("compositor: alpha of plane '" + sp.name + "' is " + std::to_string(alpha.columns) + "x" +
                          std::to_string(alpha.rows) + ", the plane has " + std::to_string(sp.columns()) + "x" +
                          std::to_string(sp.rows()) + " texels");
  impl_->egl.make_current();
  const auto t0 = Clock::now();
  glBindTexture(GL_TEXTURE_2D, impl_->planes[j].tex.get());
  glPixelStorei(GL_UNPACK_ALIGNMENT, 2);
  glTexSubImage2D(GL_TEXTURE_2D, 0, 0, 0, sp.columns(), sp.rows(), GL_RGB, GL_UNSIGNED_SHORT, alpha.alpha_unorm16.data());
  check_gl("a plane's alpha upload");
  impl_->pending_upload_ms += ms_since(t0);
}

RgbImage Compositor::render(const Eigen::Matrix4d& T_cam_enu, const RgbImage& bg, CompositorTimings* timings) {
  const IgnoreDriverLeaks ignore_driver_leaks;
  Impl& m = *impl_;
  if (bg.width != m.width || bg.height != m.height ||
      bg.rgb.size() != static_cast<std::size_t>(m.width) * static_cast<std::size_t>(m.height) * 3)
    throw InvalidArgument("compositor: background is " + std::to_string(bg.width) + "x" + std::to_string(bg.height) +
                          ", the HMD model's imager is " + std::to_string(m.width) + "x" + std::to_string(m.height));
  if (!T_cam_enu.allFinite()) throw InvalidArgument("compositor: T_cam_enu is not finite");
  const Eigen::Matrix3d R = T_cam_enu.topLeftCorner<3, 3>();
  if ((R * R.transpose() - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > 1e-6 || R.determinant() < 0 ||
      (T_cam_enu.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() > 0)
    throw InvalidArgument("compositor: T_cam_enu is not a rigid transform");
  m.egl.make_current();
  CompositorTimings t;
  t.ms_upload = m.pending_upload_ms;
  m.pending_upload_ms = 0;
  auto t0 = Clock::now();
  if (!m.cpu_warp) {
    glBindTexture(GL_TEXTURE_2D, m.globj.background_tex.get());
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glTexSubImage2D(GL_TEXTURE_2D, 0, 0, 0, m.width, m.height, GL_RGB, GL_UNSIGNED_BYTE, bg.rgb.data());
    check_gl("the background upload");
  }
  t.ms_upload += ms_since(t0);

  // Pinhole projection, camera frame (x right, y down, z forward) to clip space with window
  // row = image row (no flip): ndc_x = 2 (u + 0.5) / W - 1 for u = f x / z + cx.
  const PinholeCamera& p = m.pin;
  const double n = m.options.near_m, f = m.options.far_m;
  Eigen::Matrix4d P = Eigen::Matrix4d::Zero();
  P(0, 0) = 2 * p.f_px / p.width_px;
  P(0, 2) = 2 * (p.cx_px + 0.5) / p.width_px - 1;
  P(1, 1) = 2 * p.f_px / p.height_px;
  P(1, 2) = 2 * (p.cy_px + 0.5) / p.height_px - 1;
  P(2, 2) = (f + n) / (f - n);
  P(2, 3) = -2 * f * n / (f - n);
  P(3, 2) = 1;
  const Eigen::Matrix4f M = (P * T_cam_enu).cast<float>();

  t0 = Clock::now();
  glBindFramebuffer(GL_FRAMEBUFFER, m.globj.pin_fbo.get());
  glViewport(0, 0, p.width_px, p.height_px);
  glDisable(GL_CULL_FACE);
  glDisable(GL_BLEND);
  glEnable(GL_DEPTH_TEST);
  glDepthFunc(GL_LESS);
  const GLfloat zero[4] = {0, 0, 0, 0};
  // Planes into attachment 0 (their own depth), then the model into attachment 1.
  GLenum buffer = GL_COLOR_ATTACHMENT0;
  glDrawBuffers(1, &buffer);
  glClearBufferfv(GL_COLOR, 0, zero);
  glClear(GL_DEPTH_BUFFER_BIT);
  glUseProgram(m.globj.scene_program.get());
  glUniformMatrix4fv(glGetUniformLocation(m.globj.scene_program.get(), "M"), 1, GL_FALSE, M.data());
  glUniform1i(glGetUniformLocation(m.globj.scene_program.get(), "alpha"), 0);
  glActiveTexture(GL_TEXTURE0);
  for (const auto& pl : m.planes) {
    glBindTexture(GL_TEXTURE_2D, pl.tex.get());
    glBindVertexArray(pl.vao.get());
    glDrawArrays(GL_TRIANGLES, 0, 6);
  }
  buffer = GL_COLOR_ATTACHMENT1;
  glDrawBuffers(1, &buffer);
  glClearBufferfv(GL_COLOR, 0, zero);
  glClear(GL_DEPTH_BUFFER_BIT);
  glEnable(GL_FRAMEBUFFER_SRGB);
  if (m.model_vertices > 0) {
    glUseProgram(m.globj.model_program.get());
    glUniformMatrix4fv(glGetUniformLocation(m.globj.model_program.get(), "M"), 1, GL_FALSE, M.data());
    glBindVertexArray(m.globj.model_vao.get());
    glDrawArrays(GL_TRIANGLES, 0, m.model_vertices);
  }
  glFinish();
  glDisable(GL_FRAMEBUFFER_SRGB);
  check_gl("the pinhole draw");
  t.ms_draw = ms_since(t0);

  if (m.cpu_warp) {
    t0 = Clock::now();
    glPixelStorei(GL_PACK_ALIGNMENT, 4);
    glReadBuffer(GL_COLOR_ATTACHMENT0);
    glReadPixels(0, 0, p.width_px, p.height_px, GL_RGBA, GL_UNSIGNED_INT_2_10_10_10_REV, m.pin_planes.data());
    glReadBuffer(GL_COLOR_ATTACHMENT1);
    glReadPixels(0, 0, p.width_px, p.height_px, GL_RGBA, GL_UNSIGNED_BYTE, m.pin_model.data());
    check_gl("the pinhole readback");
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    glBindVertexArray(0);
    t.ms_readback = ms_since(t0);
    t0 = Clock::now();
    RgbImage out;
    out.width = m.width, out.height = m.height;
    out.rgb.resize(bg.rgb.size());
    m.warp_on_cpu(bg, out);
    t.ms_warp = ms_since(t0);
    if (timings) *timings = t;
    return out;
  }

  t0 = Clock::now();
  glBindFramebuffer(GL_FRAMEBUFFER, m.globj.out_fbo.get());
  buffer = GL_COLOR_ATTACHMENT0;
  glDrawBuffers(1, &buffer);
  glViewport(0, 0, m.width, m.height);
  glDisable(GL_DEPTH_TEST);
  glUseProgram(m.globj.warp_program.get());
  const GLuint tex[4] = {m.globj.lut_tex.get(), m.globj.background_tex.get(), m.globj.planes_tex.get(),
                         m.globj.model_tex.get()};
  const char* names[4] = {"lut", "background", "planes", "model"};
  for (int k = 0; k < 4; ++k) {
    glActiveTexture(static_cast<GLenum>(GL_TEXTURE0 + k));
    glBindTexture(GL_TEXTURE_2D, tex[k]);
    glUniform1i(glGetUniformLocation(m.globj.warp_program.get(), names[k]), k);
  }
  glUniform1i(glGetUniformLocation(m.globj.warp_program.get(), "srgb"), m.options.srgb ? 1 : 0);
  glBindVertexArray(m.globj.empty_vao.get());
  glDrawArrays(GL_TRIANGLES, 0, 3);
  glFinish();
  check_gl("the warp");
  t.ms_warp = ms_since(t0);
  glActiveTexture(GL_TEXTURE0);

  t0 = Clock::now();
  RgbImage out;
  out.width = m.width, out.height = m.height;
  out.rgb.resize(static_cast<std::size_t>(m.width) * static_cast<std::size_t>(m.height) * 3);
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  glReadPixels(0, 0, m.width, m.height, GL_RGB, GL_UNSIGNED_BYTE, out.rgb.data());
  check_gl("the readback");
  glBindFramebuffer(GL_FRAMEBUFFER, 0);
  glBindVertexArray(0);
  t.ms_readback = ms_since(t0);
  if (timings) *timings = t;
  return out;
}

}  // namespace skyshade::runtime
