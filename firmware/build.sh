#!/usr/bin/env bash
# Builds the mbrl app into a Crazyflie 2.x firmware image against your crazyflie-firmware clone.
#
#   git clone --recursive https://github.com/bitcraze/crazyflie-firmware ~/crazyflie-firmware
#   git -C ~/crazyflie-firmware checkout 2026.08 && git -C ~/crazyflie-firmware submodule update --init --recursive
#   firmware/build.sh ~/crazyflie-firmware            # -> firmware/mbrl_app/build/cf2.bin
#   firmware/build.sh ~/crazyflie-firmware cload      # then flash it (Crazyflie in bootloader mode)
#
# Out-of-tree build (the release's tools/make/oot.mk): cf2_defconfig merged with
# mbrl_app/app-config; the build directory is firmware/mbrl_app/build. Needs arm-none-eabi-gcc
# and python3. Pinned and tested release: 2026.08 (see firmware/README.md).
set -euo pipefail
PINNED=2026.08
fw="${1:?usage: firmware/build.sh FIRMWARE_DIR [make target]}"
fw="$(cd "$fw" && pwd)"
shift
app="$(cd "$(dirname "${BASH_SOURCE[0]}")/mbrl_app" && pwd)"
for f in tools/make/oot.mk configs/cf2_defconfig vendor/FreeRTOS/include/FreeRTOS.h \
         vendor/CMSIS/CMSIS/DSP/Include/arm_math.h vendor/libdw1000/inc/libdw1000.h; do
  if [ ! -f "$fw/$f" ]; then
    echo "build.sh: $fw/$f missing: not a crazyflie-firmware clone with its submodules" \
         "(git submodule update --init --recursive)" >&2
    exit 2
  fi
done
command -v arm-none-eabi-gcc >/dev/null || { echo "build.sh: arm-none-eabi-gcc not found" >&2; exit 127; }
release="$(git -C "$fw" describe --tags --always 2>/dev/null || echo unknown)"
if [ "$release" != "$PINNED" ]; then
  echo "build.sh: warning: $fw is at $release, the app is checked against $PINNED" >&2
fi
cd "$app"
jobs="${JOBS:-$(nproc)}"
if [ $# -gt 0 ]; then
  make CRAZYFLIE_BASE="$fw" "$@"
  exit
fi
[ -f build/.config ] || make CRAZYFLIE_BASE="$fw" cf2_defconfig
make CRAZYFLIE_BASE="$fw" -j"$jobs"
arm-none-eabi-size build/cf2.elf
ls -l build/cf2.bin
echo "build.sh: built build/cf2.bin against crazyflie-firmware $release"
