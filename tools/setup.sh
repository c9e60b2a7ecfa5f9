#!/usr/bin/env bash
# One set-up for every machine: Debian packages, a virtual environment, the package itself.
#   bash tools/setup.sh demo [demo args...]   set up, then run `soundmap demo` (the main job)
#   bash tools/setup.sh test                  set up with tests, then run ctest and pytest
#   bash tools/setup.sh install               set up only
# Environment: SOUNDMAP_VENV (default .venv in the checkout), SOUNDMAP_SKIP_APT=1 to skip apt,
# SOUNDMAP_SANITIZE=0 to leave out the ASan + UBSan ctest run (tools/sanitize.sh) of `test`.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
mode="${1:-install}"
[ $# -gt 0 ] && shift
venv="${SOUNDMAP_VENV:-$here/.venv}"
jobs="$(nproc 2>/dev/null || echo 2)"

say() { printf '\n== %s\n' "$*"; }

apt_packages=(
  build-essential pkg-config
  libeigen3-dev libfftw3-dev
  libompl-dev libboost-graph-dev libboost-serialization-dev libboost-filesystem-dev libboost-system-dev
  libmrpt-slam-dev libmrpt-maps-dev libmrpt-obs-dev libmrpt-poses-dev libmrpt-bayes-dev
  libgtest-dev
  libsndfile1 libsndfile1-dev nlohmann-json3-dev
  # Live microphones (soundmap live, through the sounddevice extra).
  libportaudio2
  # Sound library (soundmap data prepare): real recordings, about 115 MB of downloads.
  gcompris-qt-data asterisk-core-sounds-en-wav asterisk-core-sounds-it-wav
  sound-theme-freedesktop oxygen-sounds scratch minetest-data
)

install_apt() {
  if [ "${SOUNDMAP_SKIP_APT:-0}" = "1" ]; then return; fi
  missing=()
  for p in "${apt_packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -eq 0 ]; then say "Debian packages: all present"; return; fi
  say "Debian packages: installing ${missing[*]}"
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}

install_build_tools() {
  if [ ! -x "$venv/bin/python" ]; then
    say "virtual environment: $venv"
    python3 -m venv "$venv"
  fi
  "$venv/bin/python" -m pip install -q --upgrade pip
  # Build requirements go in first so the package builds without isolation: a fixed build
  # directory then keeps CMake's cache and rebuilds only what changed.
  "$venv/bin/python" -m pip install -q "scikit-build-core>=0.10" "pybind11>=2.12" ninja cmake
}

install_package() {
  local with_tests="$1"
  # The optional extras (ROS bags, live input, Dask batches, the rerun viewer) are installed too:
  # every command works after set-up.
  local extras="[ros,live,batch,view]" defines=()
  if [ "$with_tests" = "1" ]; then
    extras="[test,ros,live,batch,view]"
    defines=(-Ccmake.define.SOUNDMAP_BUILD_TESTS=ON)
  fi
  say "building and installing soundmap$extras ($jobs jobs)"
  CMAKE_BUILD_PARALLEL_LEVEL="$jobs" "$venv/bin/python" -m pip install -q --no-build-isolation \
    -Cbuild-dir=build/py "${defines[@]}" -e ".$extras"
}

install_python() { install_build_tools; install_package "$1"; }

prepare_data() {
  # Sound library and default PCMs models (deterministic; skipped when already prepared).
  say "sound library and default models"
  "$venv/bin/soundmap" data prepare
}

case "$mode" in
  install)
    install_apt; install_python 0; prepare_data ;;
  demo)
    install_apt; install_python 0; prepare_data
    say "soundmap demo $*"
    "$venv/bin/soundmap" demo "$@" ;;
  test)
    install_apt
    install_build_tools
    # The C++ tests and examples under ASan + UBSan (tools/sanitize.sh, docs/robustness.md) need
    # a second build of the C++ code: it starts now, in the background at the lowest priority,
    # and takes the cycles the steps below leave idle (downloads, serial links and decoding,
    # the test suite's tail); its ctest runs after pytest. SOUNDMAP_SANITIZE=0 leaves it out
    # of a quicker local run (CI runs it).
    asan_pid="" asan_log="$here/build/asan-build.log"
    if [ "${SOUNDMAP_SANITIZE:-1}" != "0" ]; then
      mkdir -p "$here/build"
      say "sanitizer build started in the background (log: $asan_log)"
      # Its own session, so a failing step below stops the whole build (the trap), not just bash.
      setsid nice -n 19 bash "$here/tools/sanitize.sh" build >"$asan_log" 2>&1 &
      asan_pid=$!
      trap '[ -n "$asan_pid" ] && kill -- "-$asan_pid" 2>/dev/null || true' EXIT
    fi
    install_package 1; prepare_data
    say "ctest (C++ unit tests and example smoke runs)"
    ctest --test-dir build/py --output-on-failure -j "$jobs"
    say "pytest"
    "$venv/bin/python" -m pytest -q tests/python "$@"
    if [ -n "$asan_pid" ]; then
      say "sanitizers (ASan + UBSan; SOUNDMAP_SANITIZE=0 skips): waiting for the build"
      asan_status=0
      wait "$asan_pid" || asan_status=$?
      asan_pid=""
      tail -n 3 "$asan_log"
      if [ "$asan_status" -ne 0 ]; then
        echo "sanitizer build failed (exit $asan_status); its log:" >&2
        tail -n 80 "$asan_log" >&2
        exit 1
      fi
      bash "$here/tools/sanitize.sh" test
    fi ;;
  *)
    echo "usage: bash tools/setup.sh {install|demo|test} [args...]" >&2; exit 2 ;;
esac
