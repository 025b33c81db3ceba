#include "skyshade/runtime/egl_context.hpp"

#include <EGL/egl.h>
#include <EGL/eglext.h>
#define GL_GLEXT_PROTOTYPES 1
#include <GL/glcorearb.h>

#include <cstdio>
#include <cstring>
#include <string>

#include "skyshade/error.hpp"

namespace skyshade::runtime {

namespace {
std::string egl_error() {
  char buf[32];
  std::snprintf(buf, sizeof buf, "EGL error 0x%04X", static_cast<unsigned>(eglGetError()));
  return buf;
}
}  // namespace

struct EglContext::Impl {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLContext context = EGL_NO_CONTEXT;
  ~Impl() {
    if (display != EGL_NO_DISPLAY) {
      eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
      if (context != EGL_NO_CONTEXT) eglDestroyContext(display, context);
      eglTerminate(display);
      eglReleaseThread();
    }
  }
};

EglContext::EglContext(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
EglContext::~EglContext() = default;
EglContext::EglContext(EglContext&&) noexcept = default;
EglContext& EglContext::operator=(EglContext&&) noexcept = default;

EglContext EglContext::create() {
  const char* ext = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  if (!ext || !std::strstr(ext, "EGL_MESA_platform_surfaceless"))
    throw IoError("EGL: no EGL_MESA_platform_surfaceless among the client extensions (" +
                  std::string(ext ? ext : "none: no EGL client library or driver") + ")");
  const auto get_display =
      reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(eglGetProcAddress("eglGetPlatformDisplayEXT"));
  if (!get_display) throw IoError("EGL: eglGetPlatformDisplayEXT is missing");
  auto impl = std::make_unique<Impl>();
  impl->display = get_display(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
  if (impl->display == EGL_NO_DISPLAY) throw IoError("EGL: no surfaceless display (" + egl_error() + ")");
  EGLint major = 0, minor = 0;
  if (!eglInitialize(impl->display, &major, &minor)) {
    impl->display = EGL_NO_DISPLAY;
    throw IoError("EGL: eglInitialize failed on the surfaceless platform (" + egl_error() + ")");
  }
  if (!eglBindAPI(EGL_OPENGL_API)) throw IoError("EGL: eglBindAPI(EGL_OPENGL_API) failed (" + egl_error() + ")");
  const EGLint attributes[] = {EGL_CONTEXT_MAJOR_VERSION, 3, EGL_CONTEXT_MINOR_VERSION, 3,
                               EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT, EGL_NONE};
  // EGL_KHR_no_config_context: no surface, so no config is needed.
  impl->context = eglCreateContext(impl->display, EGL_NO_CONFIG_KHR, EGL_NO_CONTEXT, attributes);
  if (impl->context == EGL_NO_CONTEXT)
    throw IoError("EGL: no OpenGL 3.3 core context (" + egl_error() + ")");
  EglContext c(std::move(impl));
  c.make_current();
  return c;
}

void EglContext::make_current() const {
  if (!eglMakeCurrent(impl_->display, EGL_NO_SURFACE, EGL_NO_SURFACE, impl_->context))
    throw IoError("EGL: eglMakeCurrent failed (" + egl_error() + ")");
}

std::string EglContext::gl_version() const {
  const auto* s = glGetString(GL_VERSION);
  return s ? reinterpret_cast<const char*>(s) : "";
}
std::string EglContext::gl_renderer() const {
  const auto* s = glGetString(GL_RENDERER);
  return s ? reinterpret_cast<const char*>(s) : "";
}

}  // namespace skyshade::runtime
