#!/usr/bin/env bash
# Installs the Debian packages the project needs, only those that are missing.
# Sourced by scripts/test and scripts/demo; safe to run repeatedly.
set -euo pipefail

CIDER_PACKAGES=(
  build-essential cmake ninja-build pkg-config
  libembree-dev          # ray tracing kernels (Embree 3.13)
  libopenimageio-dev     # EXR/PNG image I/O
  libopenexr-dev
  libglm-dev
  libtinygltf-dev        # glTF 2.0 loader
  libeigen3-dev
  libsleef-dev           # the fit kernels' exp / log: SLEEF's deterministic functions (same results on every ISA level)
  libgtest-dev
  libtbb-dev             # oneTBB parallelism
  nlohmann-json3-dev
  libcli11-dev
  libbenchmark-dev
  libopencv-core-dev libopencv-imgproc-dev libopencv-calib3d-dev   # calibration
  python3-matplotlib     # report plots (python3-numpy comes with it)
  libceres-dev           # benchmark only: Ceres' TinySolver, the LM peer in `cider bench fit`
  pybind11-dev python3-dev python3-numpy   # the Python module (docs/python.md)
)

# What the tests need besides: a single-node Slurm cluster (tests/test_slurm.sh, scripts/slurm-local),
# pytest for the Python module, Chromium for the HTML report.
CIDER_TEST_PACKAGES=(
  slurm-wlm munge
  python3-pytest         # the Python module's tests (python/tests)
  chromium               # the HTML report's browser test (tests/test_report_html.sh)
)

cider_install_deps() { cider_install_packages "${CIDER_PACKAGES[@]}"; }
cider_install_test_deps() { cider_install_packages "${CIDER_TEST_PACKAGES[@]}"; }

cider_install_packages() {
  local missing=()
  for p in "$@"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "[deps] installing: ${missing[*]}" >&2
    local sudo=""
    [ "$(id -u)" -ne 0 ] && sudo="sudo"
    $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq
    $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
  fi
}

cider_build() {
  local root
  root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
  cmake -S "$root" -B "$root/build" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
  cmake --build "$root/build" -j "$(nproc)"
}
