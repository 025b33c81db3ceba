#!/usr/bin/env bash
# README command 2: set up a fresh Debian 12 machine and run the whole test suite:
# a warnings-as-errors build, then the same suite under AddressSanitizer + UBSan.
#   scripts/test.sh            both builds (what CI runs)
#   scripts/test.sh --quick    the normal build only
set -euo pipefail
cd "$(dirname "$0")/.."
bash cmake/install-deps.sh
jobs=$(nproc)

run_suite() {  # name, extra cmake args...
  local dir=build/$1
  shift
  cmake -S . -B "$dir" -G Ninja -DSKYSHADE_WERROR=ON "$@" >/dev/null
  cmake --build "$dir" -j "$jobs"
  (cd "$dir" && ctest -j "$jobs" --output-on-failure --timeout 600)
}

echo "== test suite (RelWithDebInfo, -Werror) =="
run_suite test -DCMAKE_BUILD_TYPE=RelWithDebInfo
if [ "${1:-}" != "--quick" ]; then
  echo "== test suite under ASan + UBSan =="
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=0:strict_string_checks=1
  export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
  # -O2 -g: every sanitizer check stays, the renderer-heavy tests stay fast enough for CI.
  run_suite asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DSKYSHADE_SANITIZE=ON -DSKYSHADE_BUILD_BENCH=OFF
fi
