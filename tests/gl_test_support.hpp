#pragma once
// For the tests that render through EGL/OpenGL (Mesa llvmpipe here).
#if defined(__SANITIZE_ADDRESS__)
#include <sanitizer/lsan_interface.h>
// llvmpipe's JIT-compiled shader code keeps 8 x 56 bytes it never frees (frames in "<unknown
// module>", not in skyshade): LeakSanitizer is told to ignore what llvmpipe allocates while the
// GL tests run. Everything else (ASan, UBSan) stays on.
struct IgnoreLlvmpipeLeaks {
  IgnoreLlvmpipeLeaks() { __lsan_disable(); }
  ~IgnoreLlvmpipeLeaks() { __lsan_enable(); }
};
#else
struct IgnoreLlvmpipeLeaks {
  IgnoreLlvmpipeLeaks() {}  // user-provided: a guard variable, not unused
  ~IgnoreLlvmpipeLeaks() {}
};
#endif
