# base: the layer under every module. Error types, the one parallel-for and worker pool, RAII for
# C handles, LeakSanitizer scopes. Links nothing of skyshade's and no third-party library
# (docs/ARCHITECTURE.md).
find_package(Threads REQUIRED)
skyshade_module(base
  SOURCES src/error.cpp src/parse_number.cpp src/read_file.cpp src/resource_limits.cpp src/write_file.cpp
  PUBLIC_DEPS Threads::Threads
  PRIVATE_DEPS)
