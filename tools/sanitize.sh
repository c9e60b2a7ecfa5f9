#!/usr/bin/env bash
# The C++ tests and example smoke runs under AddressSanitizer + UndefinedBehaviorSanitizer
# (issue #12, acceptance 4): a separate build folder (build/asan), no Python module, every
# sanitizer report fatal (-fno-sanitize-recover=all), float-to-int overflow included.
#   bash tools/sanitize.sh            configure, build, run ctest; exit 1 on any report
#   bash tools/sanitize.sh build      configure and build only (tools/setup.sh test starts this
#                                     in the background, niced, while the main build and the
#                                     tests run: it uses the cycles they leave idle)
#   bash tools/sanitize.sh test       run ctest on a finished build only
# Environment: SOUNDMAP_ASAN_DIR (default build/asan), SOUNDMAP_JOBS (default nproc).
# Leak reports from third-party libraries (MRPT, OMPL, ...) are suppressed by
# tools/sanitizers/lsan.supp, which names only those libraries' frames: a leak whose stack
# has no third-party frame to match (soundmap's own code) is still reported and fails.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
build="${SOUNDMAP_ASAN_DIR:-$here/build/asan}"
jobs="${SOUNDMAP_JOBS:-$(nproc 2>/dev/null || echo 2)}"
cmake_bin="cmake"
[ -x "$here/.venv/bin/cmake" ] && cmake_bin="$here/.venv/bin/cmake"
gen=()
if command -v ninja >/dev/null 2>&1 || [ -x "$here/.venv/bin/ninja" ]; then
  gen=(-G Ninja)
  [ -x "$here/.venv/bin/ninja" ] && gen+=(-DCMAKE_MAKE_PROGRAM="$here/.venv/bin/ninja")
fi

phase="${1:-all}"
case "$phase" in all|build|test) ;; *) echo "usage: bash tools/sanitize.sh [all|build|test]" >&2; exit 2 ;; esac

flags="-fsanitize=address,undefined -fsanitize=float-cast-overflow -fno-sanitize-recover=all -fno-omit-frame-pointer"
start=$(date +%s)
if [ "$phase" != "test" ]; then
  printf '\n== sanitizer build (%s, %s jobs): %s\n' "$build" "$jobs" "$flags"
  "$cmake_bin" -S "$here" -B "$build" "${gen[@]}" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DSOUNDMAP_BUILD_PYTHON=OFF -DSOUNDMAP_BUILD_TESTS=ON -DSOUNDMAP_BUILD_EXAMPLES=ON \
    -DCMAKE_CXX_FLAGS="$flags" -DCMAKE_EXE_LINKER_FLAGS="-fsanitize=address,undefined" \
    -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1 -DNDEBUG" >/dev/null
  "$cmake_bin" --build "$build" -j "$jobs"
  built=$(date +%s)
  printf '\n== sanitizer build done in %ss\n' "$((built - start))"
  [ "$phase" = "build" ] && exit 0
fi
built=$(date +%s)
if [ ! -f "$build/CTestTestfile.cmake" ]; then
  echo "sanitize.sh: no sanitizer build in $build: run 'bash tools/sanitize.sh build' first" >&2
  exit 1
fi

supp="$here/tools/sanitizers"
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:halt_on_error=1:strict_string_checks=1:detect_stack_use_after_return=1"
export LSAN_OPTIONS="suppressions=$supp/lsan.supp:print_suppressions=0"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
printf '\n== ctest under ASan + UBSan\n'
status=0
ctest --test-dir "$build" --output-on-failure --no-tests=error -j "$jobs" --timeout 900 2>&1 | tee "$build/ctest.log" \
  || status=$?
end=$(date +%s)
reports=$(grep -cE "ERROR: (AddressSanitizer|LeakSanitizer)|runtime error:" "$build/ctest.log" || true)
if [ "$phase" = "test" ]; then
  printf '\n== sanitizers: ctest %ss, %s report(s)\n' "$((end - built))" "$reports"
else
  printf '\n== sanitizers: build %ss, ctest %ss, %s report(s)\n' "$((built - start))" "$((end - built))" "$reports"
fi
if [ "$status" -ne 0 ] || [ "$reports" -ne 0 ]; then exit 1; fi
