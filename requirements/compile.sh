#!/usr/bin/env bash
# Regenerates the lock files from pyproject.toml: `bash requirements/compile.sh` (needs network).
#   cpu.txt: extras dev + bench, every OS, Python >= 3.11, one version of each package for all of
#            them (uv's `--fork-strategy fewest`), so the set CI tests on Python 3.11 is the set a
#            user installs on 3.12 too. CI (.ci/run) installs it; the README's commands use it.
#   gpu.txt: extras gpu + dev for Linux x86_64 on Python 3.12 (the GPU machines' Python); resolved,
#            not installed by CI (no GPU there).
# --upgrade takes the newest releases pyproject.toml allows; without it uv keeps the current pins
# where they still fit. Run `bash .ci/run` on the new lock before committing it.
set -euo pipefail
cd "$(dirname "$0")/.."
UV_VERSION=0.13.15
if ! command -v uv >/dev/null || [ "$(uv --version | cut -d' ' -f2)" != "$UV_VERSION" ]; then
  echo "requirements/compile.sh: needs uv $UV_VERSION on PATH (pip install uv==$UV_VERSION)" >&2
  exit 1
fi
common=(--quiet --annotation-style line "$@")
# the header records this script (not uv's own command line) as the way to regenerate
export UV_CUSTOM_COMPILE_COMMAND="bash requirements/compile.sh"
uv pip compile pyproject.toml --extra dev --extra bench -c requirements/pins.in \
  --universal --fork-strategy fewest --python-version 3.11 "${common[@]}" -o requirements/cpu.txt
uv pip compile pyproject.toml --extra gpu --extra dev \
  --python-version 3.12 --python-platform x86_64-manylinux_2_28 "${common[@]}" -o requirements/gpu.txt
echo "requirements/compile.sh: wrote requirements/cpu.txt ($(grep -c '==' requirements/cpu.txt) pins)" \
  "and requirements/gpu.txt ($(grep -c '==' requirements/gpu.txt) pins)"
