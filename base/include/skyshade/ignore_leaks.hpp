#pragma once
// Tells LeakSanitizer to ignore what is allocated while one of these lives, around calls into
// third-party code that leaks (each use says what and why). Everything else stays checked; a
// no-op outside ASan builds.
#if defined(__SANITIZE_ADDRESS__)
#include <sanitizer/lsan_interface.h>
#endif

namespace skyshade {

struct IgnoreLeaksInScope {
#if defined(__SANITIZE_ADDRESS__)
  IgnoreLeaksInScope() { __lsan_disable(); }
  ~IgnoreLeaksInScope() { __lsan_enable(); }
#else
  IgnoreLeaksInScope() {}  // user-provided: a guard variable, not unused
  ~IgnoreLeaksInScope() {}
#endif
  IgnoreLeaksInScope(const IgnoreLeaksInScope&) = delete;
  IgnoreLeaksInScope& operator=(const IgnoreLeaksInScope&) = delete;
};

}  // namespace skyshade
