#!/usr/bin/env bash
# Downloads crazyflow 0.4.0 (the sim benchmark's peer), mbrl-lib 0.2.0 (an MPC benchmark
# baseline, pure Python, used --no-deps) and the packages they need that the GPU machine lacks,
# as Python 3.12 x86-64 wheels, into ./.whl_cf of the current repo (git-ignored). The GPU machine
# has jax 0.11.2 + CUDA, flax, optax, chex (absl-py), numpy, scipy, torch, matplotlib (pillow),
# PyYAML and no network; mujoco, mujoco-mjx, trimesh, glfw and pyopengl come from .whl
# (../shared/gpu/fetch_wheels.sh). crazyflow pins jax!=0.10.2,>=0.7.0, so 0.11.2 is allowed.
#
# casadi (93 MB wheel, over the 64 MiB carry limit with .whl) is repacked to its core: crazyflow
# builds CasADi symbols at import time, but its numeric JAX simulation never loads a solver plugin,
# so only casadi.py, _casadi.so and libcasadi.so.3.7 are kept (~7 MB).
#
# On the device:
#   python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl .whl_cf/*.whl
#   export PYTHONPATH=/tmp/site:$PWD
#   python3 -m benchmarks.sim_throughput --backends fast,mjx,crazyflow --crazyflow-python python3 ...
set -euo pipefail
OUT=.whl_cf
mkdir -p "$OUT"
grep -qx "/$OUT/" .git/info/exclude 2>/dev/null || echo "/$OUT/" >> .git/info/exclude
PLAT=""
for n in 17 24 27 28 31 34 35; do PLAT="$PLAT --platform manylinux_2_${n}_x86_64"; done
PLAT="$PLAT --platform manylinux2014_x86_64 --platform manylinux1_x86_64"
PKGS=(
  crazyflow==0.4.0 casadi==3.8.2
  gymnasium==1.4.0 farama-notifications==0.0.6 cloudpickle==3.1.3
  imageio==2.38.2 einops==0.8.2 ml_collections==1.1.0
  array-api-compat==1.16.0 array-api-extra==0.11.5
  mbrl==0.2.0 termcolor==3.4.0
  "$@"
)
for p in "${PKGS[@]}"; do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp $PLAT -d "$OUT" "$p"
done
python3 - "$OUT" <<'EOF'
import base64, glob, hashlib, os, sys, zipfile

(src,) = glob.glob(os.path.join(sys.argv[1], "casadi-*.whl"))
keep = ("casadi/__init__.py", "casadi/casadi.py", "casadi/_casadi.so", "casadi/libcasadi.so.3.7")
tmp = src + ".slim"
with zipfile.ZipFile(src) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
    record_name = next(n for n in zin.namelist() if n.endswith(".dist-info/RECORD"))
    rows = []
    for info in zin.infolist():
        name = info.filename
        if name == record_name or not (name in keep or ".dist-info/" in name):
            continue
        data = zin.read(name)
        zout.writestr(info, data)
        digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        rows.append(f"{name},sha256={digest},{len(data)}")
    zout.writestr(record_name, "\n".join(rows + [f"{record_name},,"]) + "\n")
os.replace(tmp, src)
print(f"casadi repacked: {os.path.getsize(src) / 1e6:.1f} MB")
EOF
ls -1 "$OUT"
du -sh "$OUT"
