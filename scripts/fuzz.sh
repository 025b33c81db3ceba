#!/usr/bin/env bash
# Builds the libFuzzer targets (clang, ASan + UBSan, coverage) and runs each for a bounded time on
# seeds made from fixtures/ and from the skyshade tool itself (docs/FUZZING.md).
#   scripts/fuzz.sh [--ci] [--no-build] [SECONDS_PER_TARGET] [TARGET ...]     (default 20 s, every target)
# --ci (what .ci/run does): the seeds and every regression input must pass (that is
# deterministic and fails the run); what the timed mutation finds is reported and saved, but does
# not fail the run, so that a new finding in CI's seconds never blocks a landing of other work.
# Needs a skyshade already built in build/test (scripts/test.sh builds it first) for the seeds.
# Every input that ever crashed is kept in fuzz/regressions/<target>/ and replayed first; a run
# that finds something fails, with the reproducer saved under build/fuzz/findings/<target>/.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
ci=0 build=1
[ "${1:-}" = "--ci" ] && { ci=1; shift; }
# --no-build: use the targets and seeds an earlier run built (parallel lanes over one build dir).
[ "${1:-}" = "--no-build" ] && { build=0; shift; }
seconds=${1:-20}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(cameramodel corners_vnl board site sun_track image sky_json radiometry
                                     bracket_csv obj gltf scene basis recording)
skyshade=$root/build/test/cli/skyshade
[ -x "$skyshade" ] || { echo "fuzz.sh: build build/test first (scripts/test.sh --quick)" >&2; exit 2; }

launcher=()
if command -v ccache >/dev/null; then
  export CCACHE_BASEDIR="$root" CCACHE_NOHASHDIR=1
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
fi
seeds=build/fuzz/seeds
if [ "$build" = 1 ]; then
  cmake -S . -B build/fuzz -G Ninja -DSKYSHADE_FUZZ=ON -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++ \
    -DCMAKE_BUILD_TYPE=RelWithDebInfo "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O1 -g1" "-DCMAKE_C_FLAGS_RELWITHDEBINFO=-O1 -g1" \
    "${launcher[@]}" >/dev/null
  cmake --build build/fuzz -j "$(nproc)" --target "${targets[@]/#/fuzz_}"
  bash fuzz/make_seeds.sh "$skyshade" "$seeds"
fi

export ASAN_OPTIONS=detect_leaks=1:abort_on_error=0:allocator_may_return_null=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
failed=() found=()
for t in "${targets[@]}"; do
  bin=build/fuzz/fuzz/fuzz_$t
  corpus=build/fuzz/corpus/$t findings=build/fuzz/findings/$t regress=fuzz/regressions/$t
  mkdir -p "$corpus" "$findings" "$regress"
  dict=(); [ -f "fuzz/dict/$t.dict" ] && dict=(-dict="fuzz/dict/$t.dict")
  # Every input that ever crashed, and every seed, run once each: these must all pass.
  for inputs in "$regress" "$seeds/$t"; do
    compgen -G "$inputs/*" >/dev/null || continue
    if ! "$bin" -runs=0 -rss_limit_mb=2048 -timeout=10 "$inputs" >"$findings/replay.log" 2>&1; then
      echo "fuzz $t: an input of $inputs fails"; tail -30 "$findings/replay.log"; failed+=("$t"); continue 2
    fi
  done
  echo "fuzz $t: $seconds s"
  # -rss_limit_mb: a reader that allocates more than 2 GB for one input is a finding (issue 28:
  # "never a memory blow-up"); -timeout: one input may take 10 s at most (a hang).
  if ! "$bin" "$corpus" "$seeds/$t" "${dict[@]}" -max_total_time="$seconds" -rss_limit_mb=2048 -timeout=10 \
       -max_len=65536 -artifact_prefix="$findings/" -print_final_stats=1 >"$findings/run.log" 2>&1; then
    echo "fuzz $t: FOUND something, see $findings/ (copy the reproducer to $regress/ once fixed)"
    grep -E "ERROR|SUMMARY|runtime error" "$findings/run.log" | head -5
    found+=("$t")
  else
    grep -E "stat::number_of_executed_units|stat::new_units_added" "$findings/run.log" | tr '\n' ' '; echo
  fi
done
[ ${#found[@]} -gt 0 ] && echo "fuzz.sh: new findings in: ${found[*]} (reproducers under build/fuzz/findings/)"
if [ ${#failed[@]} -gt 0 ]; then
  echo "fuzz.sh: seeds or regression inputs fail in: ${failed[*]}"
  exit 1
fi
if [ ${#found[@]} -gt 0 ] && [ "$ci" = 0 ]; then exit 1; fi
echo "fuzz.sh: ${#targets[@]} targets, $seconds s each; seeds and regressions pass"
