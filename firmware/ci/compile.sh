#!/usr/bin/env bash
# CI compile of the mbrl app without a firmware tree: mbrl_core.c and mbrl_app.c with
# arm-none-eabi-gcc for the Crazyflie 2.x's STM32F405 (Cortex-M4F, the release's float ABI and
# warning flags, plus -Wextra -Werror) against firmware/ci/include, our declarations of the
# crazyflie-firmware 2026.08 API the app uses. Objects go to ${1:-build/ci} (relative to
# firmware/). Exit status: the compiler's; 127 if arm-none-eabi-gcc is missing.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:-$here/build/ci}"
cc="${ARM_CC:-arm-none-eabi-gcc}"
if ! command -v "$cc" >/dev/null 2>&1; then
  echo "compile.sh: $cc not found (apt-get install gcc-arm-none-eabi)" >&2
  exit 127
fi
mkdir -p "$out"
flags=(-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -std=gnu11 -Os
       -ffunction-sections -fdata-sections -Wall -Wextra -Wdouble-promotion -Werror
       -I"$here/ci/include" -I"$here/mbrl_app/src")
for src in mbrl_core mbrl_app; do
  "$cc" "${flags[@]}" -c "$here/mbrl_app/src/$src.c" -o "$out/$src.o"
done
arm-none-eabi-size "$out/mbrl_core.o" "$out/mbrl_app.o" 2>/dev/null || true
