#!/usr/bin/env bash
# One device call with the GPU measurements issues 3 and 6 still need, most important first
# (a call cut short still returns the logs of the steps before).
#
# Each step has its own time cap (the caps add up to about 8 minutes, inside one device
# command) and logs to $OUT/<step>.log, so a step that hangs or fails costs only its cap.
# Needs the carried wheel folders (both git-ignored):
#   ../shared/gpu/fetch_wheels.sh              -> .whl     (mujoco, mjx, hydra, orbax, ...)
#   benchmarks/fetch_crazyflow_wheels.sh       -> .whl_cf  (crazyflow, mbrl-lib, ...)
# Device command (run tool, carry [".whl", ".whl_cf"]):
#   bash benchmarks/gpu_session.sh
# Steps can be picked: bash benchmarks/gpu_session.sh profile mpc
# With little device time left: bash benchmarks/gpu_session.sh quick (breakdown + mpc, ~3 min)
# or short (quick + sim, ~5.5 min)
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu_session}
mkdir -p "$OUT"
if ls .whl/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl \
    $(ls .whl_cf/*.whl 2>/dev/null) >"$OUT/pip.log" 2>&1 || tail -5 "$OUT/pip.log"
fi
export PYTHONPATH=/tmp/site:$PWD MUJOCO_GL=disable PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv,noheader 2>/dev/null

step() {  # name, cap in seconds, command...
  local name=$1 cap=$2
  shift 2
  echo "== $name (cap ${cap}s): $*"
  local t0=$SECONDS
  timeout "$cap" "$@" >"$OUT/$name.log" 2>&1
  echo "-- rc $? after $((SECONDS - t0)) s"
  grep -v '^{"op"' "$OUT/$name.log" | tail -n 30
}

STEPS="$*"
BD_CAP=150 MPC_CAP=80 MPC_IMPLS=jax_pallas,jax,torch_eager
if [ "$STEPS" = quick ] || [ "$STEPS" = short ]; then
  # quick, ~3 min: the kernel's swish forms and the issue-6 plan numbers; short adds sim (~5.5 min)
  [ "$STEPS" = quick ] && STEPS="breakdown mpc" || STEPS="breakdown mpc sim"
  BD_CAP=100 MPC_CAP=70 MPC_IMPLS=jax_pallas,torch_eager
  SHAPES=${SHAPES:-64x4x1x2xbloopxtanh2,64x4x1x2xbloop,64x4x1x2xbloopxtanh}
fi
want() { [ -z "$STEPS" ] || [[ " $STEPS " == *" $1 "* ]]; }
# the session-3 best, then the one-MUFU-op swish forms (act tanh / tanh2: fused._swish)
SHAPES=${SHAPES:-64x4x1x2xbloop,64x4x1x2xbloopxtanh,64x4x1x2xbloopxtanh2,64x4x1x2xcatxtanh2}
CMDBUF=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL

if want breakdown; then  # cat has never run on a GPU
  step breakdown $BD_CAP python3 benchmarks/fused_tune.py --breakdown --shapes "$SHAPES"
fi
# the lowest device time of the breakdown (if it ran) is the kernel shape of the mpc step
TILE=$(python3 - "$OUT/breakdown.log" <<'PY' 2>/dev/null
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
rows = [r for r in rows if "score_dev_ms" in r]
print(min(rows, key=lambda r: r["score_dev_ms"])["shape"] if rows else "")
PY
)
TILE_ARG=${TILE:+--tile $TILE}
echo "mpc tile: ${TILE:-default}"
if want mpc; then  # the issue-6 targets: p50 <= 0.5 ms, p99 < 1 ms, >= 10x torch eager
  step mpc $MPC_CAP python3 benchmarks/mpc_throughput.py $TILE_ARG --impls $MPC_IMPLS \
    --precisions bfloat16 --reps 300 --budget-s 5
fi
if want sim; then  # issue 3: ours vs crazyflow in the same run, and the substep unroll knob
  step sim 130 python3 benchmarks/sim_throughput.py --backends fast,crazyflow \
    --batches 1024,131072 --unroll 1,5 --profile 131072 --crazyflow-python python3
fi
if want cmdbuf; then  # the same plans with XLA's command buffers (CUDA graphs) for every op kind
  step mpc_cmdbuf 40 env XLA_FLAGS="$CMDBUF" python3 benchmarks/mpc_throughput.py $TILE_ARG \
    --impls jax_pallas,torch_eager --precisions bfloat16 --reps 300 --budget-s 5
fi
if want profile; then  # where the ~0.3 ms of host-side time per fused plan goes
  step profile 70 python3 benchmarks/plan_profile.py --backend pallas --precision bfloat16 $TILE_ARG
fi
echo "logs in $OUT"
