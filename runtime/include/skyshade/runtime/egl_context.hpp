#pragma once
// An OpenGL 3.3+ core context without a window or an X server: EGL on Mesa's surfaceless
// platform (EGL_MESA_platform_surfaceless; llvmpipe on a machine without a GPU, the GPU's
// driver on one with). One RAII owner of the EGLDisplay and EGLContext (src/egl_context.cpp);
// this header does not expose EGL.
#include <memory>
#include <string>

namespace skyshade::runtime {

class EglContext {
 public:
  // Initialises EGL and creates a core context of at least 3.3, current on the calling thread.
  // Throws IoError saying which step failed (no surfaceless platform, eglInitialize,
  // eglBindAPI, no core 3.3 context, eglMakeCurrent) with the EGL error code.
  static EglContext create();
  ~EglContext();
  EglContext(EglContext&&) noexcept;
  EglContext& operator=(EglContext&&) noexcept;

  void make_current() const;    // IoError
  std::string gl_version() const;   // GL_VERSION
  std::string gl_renderer() const;  // GL_RENDERER, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"

 private:
  struct Impl;
  explicit EglContext(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace skyshade::runtime
