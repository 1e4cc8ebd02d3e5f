#!/usr/bin/env bash
# One device call with the GPU measurements issue 16 needs, most important first (a call cut
# short still returns the logs of the steps before).
#
# Each step has its own time cap and logs to $OUT/<step>.log, so a step that hangs or fails
# costs only its cap. Default steps (caps add up to about 8.5 minutes): mpc, step, raw,
# compile, flights, mpc32. `extra` (about 4 minutes): cmdbuf, compile_tf32, flights_xla; `sim` needs
# .whl_cf too (benchmarks/fetch_crazyflow_wheels.sh). `floor` (2 min): the host's dispatch floor,
# JAX and PyTorch (benchmarks/dispatch_floor.py), plain and with XLA command buffers; `paper`
# (up to 8 min): experiment=paper with the fused bf16 kernel, then with the XLA fp32 rollout;
# `hostact` (2 min): the control step with its PWMs copied back vs in pinned host memory.
# Needs the carried wheel folder (git-ignored): ../shared/gpu/fetch_wheels.sh -> .whl
# (mujoco, mjx, hydra, orbax, ...). Device command (run tool, carry [".whl"]):
#   bash benchmarks/gpu_session.sh            # or: bash benchmarks/gpu_session.sh extra
# Steps can be picked: bash benchmarks/gpu_session.sh step flights
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu_session}
mkdir -p "$OUT"
if ls .whl/*.whl >/dev/null 2>&1 && [ ! -d /tmp/site/mujoco ]; then  # not yet installed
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
  grep -v '^{"op"' "$OUT/$name.log" | grep -v '^{"impl"' | tail -n 22
  grep '^{"impl"' "$OUT/$name.log" | cut -c1-330
}

STEPS="$*"
[ -z "$STEPS" ] && STEPS="mpc step raw compile flights mpc32"
[ "$STEPS" = extra ] && STEPS="cmdbuf compile_tf32 flights_xla"
want() { [[ " $STEPS " == *" $1 "* ]]; }
# the fastest device time of the last sweep (H200, 0.695 ms plans): swish on one MUFU op
TILE=${TILE:-64x4x1x2xbloopxtanh}
CMDBUF=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL
MPC="python3 -m benchmarks.mpc_throughput --tile $TILE --reps 300 --budget-s 3"
PROF="python3 -m benchmarks.plan_profile --backend pallas --precision bfloat16 --tile $TILE"

if want mpc; then  # W in bf16: ours vs PyTorch eager and CUDA-graph, same process
  step mpc 90 $MPC --impls jax_pallas,jax,torch_eager,torch_graph --precisions bfloat16
fi
if want step; then  # one dispatch a control step (MPCController.act): wall vs busy, idle split
  step step 50 $PROF --mode step
fi
if want raw; then  # the same plan folding the model in every plan (before the prepared model)
  step raw 45 $PROF --mode plan
fi
if want compile; then  # torch.compile max-autotune at bf16, with our bf16 plan rerun beside it
  step compile 140 $MPC --impls jax_pallas,torch_compile --precisions bfloat16
fi
if want flights; then  # the fused kernel in batched flights, one launch a step for the batch
  step flights 90 python3 -m benchmarks.batched_flights --backend pallas --precision bfloat16 \
    --flights 1 10 64 --steps 50
fi
if want mpc32; then  # tf32 and fp32 (the tf32 kernel last: its compile is the unknown)
  step mpc32 100 $MPC --impls jax,torch_eager,torch_graph,jax_pallas --precisions tf32,float32
fi
if want cmdbuf; then  # the control step with XLA command buffers (CUDA graphs) for every op kind
  step cmdbuf 50 env XLA_FLAGS="$CMDBUF" $PROF --mode step
fi
if want compile_tf32; then
  step compile_tf32 120 $MPC --impls jax_pallas,torch_compile --precisions tf32
fi
if want flights_xla; then  # the XLA rollout in the same flights (the paper run's path today)
  step flights_xla 60 python3 -m benchmarks.batched_flights --backend xla --precision bfloat16 \
    --flights 1 10 --steps 50
fi
if want hostact; then  # the control step with the PWMs copied back vs written to pinned host memory
  step step_off 50 $PROF --mode step --host-action off
  step step_on 50 $PROF --mode step --host-action on
fi
if want floor; then  # the host's floor: one dispatch + the action's copy, JAX vs PyTorch
  step floor 60 python3 -m benchmarks.dispatch_floor
  step floor_cb 60 env XLA_FLAGS="$CMDBUF" python3 -m benchmarks.dispatch_floor
fi
if want paper; then  # experiment=paper with the fused kernel in bf16 (item 3), then as today (xla)
  step paper 240 python3 scripts/learn.py experiment=paper experiment.plots=false progress=false \
    planner.precision=bfloat16 planner.backend=auto hydra.run.dir="$OUT/paper_bf16"
  step paper_xla 240 python3 scripts/learn.py experiment=paper experiment.plots=false \
    progress=false hydra.run.dir="$OUT/paper_xla"
fi
if want sim; then  # as flights fly: from the floor, takeoff ramp, floor model on (both sims)
  step sim 150 python3 -m benchmarks.sim_throughput --backends fast,crazyflow --start floor \
    --batches 1024,131072 --crazyflow-python python3
fi
echo "logs in $OUT"
