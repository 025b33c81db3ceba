#!/usr/bin/env bash
# Installs every Debian 12 package skyshade builds, tests and runs with.
# Shared by the README's two commands (scripts/demo.sh, scripts/test.sh) and CI.
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config git ccache
  libeigen3-dev nlohmann-json3-dev
  libmrcal-dev mrcal python3-mrcal python3-numpy zlib1g-dev
  libopencv-dev
  libaravis-dev aravis-tools libusb-1.0-0-dev
  libv4l-dev
  libapriltag-dev
  libceres-dev
  libgeographiclib-dev
  libembree-dev
  libtinygltf-dev
  libgtest-dev libgmock-dev
  clang libfuzzer-14-dev  # the fuzz targets (scripts/fuzz.sh, docs/FUZZING.md)
  libegl-dev libgl-dev libgles-dev libegl-mesa0 libgl1-mesa-dri
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi
echo "install-deps: installing ${missing[*]}"
if [ "$(id -u)" -ne 0 ]; then
  echo "install-deps: need root to install packages (run as root or with sudo)" >&2
  exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}"
