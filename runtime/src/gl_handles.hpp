#pragma once
// Move-only owners of OpenGL object names, one type per kind: each deletes its object when it
// goes, so no path frees one by hand. The GL context that made the object must be current then
// (the compositor makes it current before its objects go). Name 0 is "none", as in GL.
#ifndef GL_GLEXT_PROTOTYPES
#define GL_GLEXT_PROTOTYPES 1
#endif
#include <GL/glcorearb.h>

#include <utility>

namespace skyshade::runtime::gl {

template <void (*Delete)(GLuint)>
class Handle {
 public:
  Handle() = default;
  explicit Handle(GLuint name) : name_(name) {}
  ~Handle() { reset(); }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  Handle(Handle&& other) noexcept : name_(std::exchange(other.name_, 0)) {}
  Handle& operator=(Handle&& other) noexcept {
    if (this != &other) {
      reset();
      name_ = std::exchange(other.name_, 0);
    }
    return *this;
  }

  GLuint get() const { return name_; }
  explicit operator bool() const { return name_ != 0; }
  // Deletes the object held, if any, and holds `name` instead.
  void reset(GLuint name = 0) {
    if (name_ != 0) Delete(name_);
    name_ = name;
  }
  // Lets the object go without deleting it (its context is gone, and the object with it).
  GLuint release() { return std::exchange(name_, 0); }

 private:
  GLuint name_ = 0;
};

namespace detail {
inline void delete_texture(GLuint n) { glDeleteTextures(1, &n); }
inline void delete_buffer(GLuint n) { glDeleteBuffers(1, &n); }
inline void delete_framebuffer(GLuint n) { glDeleteFramebuffers(1, &n); }
inline void delete_renderbuffer(GLuint n) { glDeleteRenderbuffers(1, &n); }
inline void delete_vertex_array(GLuint n) { glDeleteVertexArrays(1, &n); }
inline void delete_shader(GLuint n) { glDeleteShader(n); }
inline void delete_program(GLuint n) { glDeleteProgram(n); }
}  // namespace detail

using Texture = Handle<detail::delete_texture>;
using Buffer = Handle<detail::delete_buffer>;
using Framebuffer = Handle<detail::delete_framebuffer>;
using Renderbuffer = Handle<detail::delete_renderbuffer>;
using VertexArray = Handle<detail::delete_vertex_array>;
using Shader = Handle<detail::delete_shader>;
using Program = Handle<detail::delete_program>;

// New objects (glGen*; glCreate* for shaders and programs).
inline Texture gen_texture() {
  GLuint n = 0;
  glGenTextures(1, &n);
  return Texture(n);
}
inline Buffer gen_buffer() {
  GLuint n = 0;
  glGenBuffers(1, &n);
  return Buffer(n);
}
inline Framebuffer gen_framebuffer() {
  GLuint n = 0;
  glGenFramebuffers(1, &n);
  return Framebuffer(n);
}
inline Renderbuffer gen_renderbuffer() {
  GLuint n = 0;
  glGenRenderbuffers(1, &n);
  return Renderbuffer(n);
}
inline VertexArray gen_vertex_array() {
  GLuint n = 0;
  glGenVertexArrays(1, &n);
  return VertexArray(n);
}
inline Shader create_shader(GLenum type) { return Shader(glCreateShader(type)); }
inline Program create_program() { return Program(glCreateProgram()); }

}  // namespace skyshade::runtime::gl
