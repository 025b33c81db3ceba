#!/usr/bin/env bash
# README command 2: set up a fresh Debian 12 machine and run the whole test suite:
# a warnings-as-errors build, then the same suite under AddressSanitizer + UBSan.
#   scripts/test.sh            both builds (what CI runs)
#   scripts/test.sh --quick    the -Werror build and its suite only (everyday work)
# At the end it prints where the time went: each phase, the slowest compiles, the slowest tests
# (docs/CI.md). ccache is used when installed (install-deps installs it), keyed on paths
# relative to this checkout, so another clone of the same commit reuses its objects.
set -euo pipefail
cd "$(dirname "$0")/.."
bash cmake/install-deps.sh
jobs=$(nproc)
root=$PWD
quick=0
[ "${1:-}" = "--quick" ] && quick=1

launcher=()
if command -v ccache >/dev/null && [ "${SKYSHADE_CCACHE:-1}" = 1 ]; then
  export CCACHE_BASEDIR="$root" CCACHE_NOHASHDIR=1
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi
# -O2 with line tables only (-g1): sanitizer and gdb backtraces keep file:line, and the builds
# spend far less on debug info than with -g (docs/CI.md).
flags=(-DCMAKE_BUILD_TYPE=RelWithDebInfo "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O2 -g1 -DNDEBUG"
       "-DCMAKE_C_FLAGS_RELWITHDEBINFO=-O2 -g1 -DNDEBUG")

timings=()
phase() {  # name, command...
  local name=$1 t0=$SECONDS
  shift
  "$@"
  timings+=("$(printf '%-28s %5d s' "$name" $((SECONDS - t0)))")
}

# The slowest compile and link steps of a build, from ninja's log. (awk, not head, takes the
# first lines: head would close the pipe early, and pipefail turns sort's SIGPIPE into a failure.)
slowest_steps() {
  awk 'NR > 1 { printf "%8.1f s  %s\n", ($2 - $1) / 1000, $4 }' "$1/.ninja_log" | sort -rn | awk 'NR <= 12'
}
# The slowest tests of a ctest run, from its log.
slowest_tests() {
  sed -nE 's/.*Test +#[0-9]+: ([^ ]+) .* ([0-9.]+) sec$/\2 \1/p' "$1" | sort -rn |
    awk 'NR <= 12 { printf "%8.1f s  %s\n", $1, $2 }'
}

run_suite() {  # name, extra cmake args...
  local name=$1 dir=build/$1
  shift
  cmake -S . -B "$dir" -G Ninja -DSKYSHADE_WERROR=ON "${flags[@]}" "${launcher[@]}" "$@" >/dev/null
  phase "build $name" cmake --build "$dir" -j "$jobs"
  local log=$dir/ctest.log
  phase "tests $name" bash -c "set -o pipefail; cd '$dir' && ctest -j '$jobs' --output-on-failure --timeout 600 2>&1 | tee ctest.log"
  echo "== slowest steps of the $name build"
  slowest_steps "$dir"
  echo "== slowest tests of the $name suite"
  slowest_tests "$log"
}

echo "== test suite (RelWithDebInfo, -Werror) =="
run_suite test
if [ "$quick" = 0 ]; then
  echo "== test suite under ASan + UBSan =="
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=0:strict_string_checks=1
  export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
  run_suite asan -DSKYSHADE_SANITIZE=ON -DSKYSHADE_BUILD_BENCH=OFF
fi
echo "== where the time went"
printf '%s\n' "${timings[@]}"
if [ ${#launcher[@]} -gt 0 ]; then ccache --show-stats 2>/dev/null | grep -iE "hits|misses" || true; fi
# Both suites in one closing line (each ctest log ends with its own "N tests failed out of M").
passed=0 failed=0
for log in build/test/ctest.log build/asan/ctest.log; do
  [ -f "$log" ] && [ "$log" != build/asan/ctest.log -o "$quick" = 0 ] || continue
  read -r f n < <(sed -nE 's/.* ([0-9]+) tests failed out of ([0-9]+)$/\1 \2/p' "$log" | tail -1)
  passed=$((passed + n - f)) failed=$((failed + f))
done
echo "test.sh: $passed passed, $failed failed"
