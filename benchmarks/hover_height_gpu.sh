#!/usr/bin/env bash
# Issue 14 item 4's GPU targets for height-aware hovering, in one device call: the paper's sizes
# (experiment=hover_height_paper: E=5 of 2x250, N=5000, T=12 at 50 Hz, 12 rollouts of 10 flights)
# with the height channel (model.extra_channels=[zrange]) and cost=hover_height on the nominal
# sim, 3 seeds (run in sessions 15 and 17: benchmarks/RESULTS.md). Prints each
# run's table; the targets: >= 90% of flights at the 10 s cap, |h-h*| <= 10 cm while airborne,
# RMS pitch & roll <= 3 deg, reached with <= 3,000 trained points (the table's columns
# "at cap", "|h-h*|", "RMS p&r", "trained").
# Needs the carried wheel folder (git-ignored) as benchmarks/gpu_session.sh does. Device command
# (run tool, carry [".whl"]):  bash benchmarks/hover_height_gpu.sh [seeds...]   (default: 0 1 2)
# Each seed is capped at CAP seconds (default 540: experiment=paper took 4.4 min on one H100, so
# within a 10-minute device call pass one seed a call: bash benchmarks/hover_height_gpu.sh 1).
# Three seeds side by side on one GPU (session 17: 555 s for R0-R10 of each on one H100), with
# XLA_PYTHON_CLIENT_PREALLOCATE=false: for s in 0 1 2; do (bash ... $s &); done; wait (wait, not
# pgrep -f: the device command's own command line holds the script's name); the rest with
# python scripts/learn.py resume_dir=/tmp/hover_height_runs/seedS.
# DRIFT=1 adds experiment=hover_drift's levers at the paper's sizes (the velocity estimate's
# drift term, blind yaw, relative height, height terms x5; benchmarks/RESULTS.md, "The onboard
# velocity estimate"): DRIFT=1 bash benchmarks/hover_height_gpu.sh 0 (the paper's random shooter
# kept). EXP=hover_drift_paper runs experiment=hover_drift at the paper's sizes instead (its MPPI,
# 1600 random points and offset estimate too; no DRIFT needed): EXP=hover_drift_paper CAP=270
# bash benchmarks/hover_height_gpu.sh 0 1
# EXTRA="a=1 b=2" appends hydra overrides to every seed (a lever to measure) and TAG names its
# outputs: $OUT/<TAG>seedS.log and $OUT/<TAG>seedS.tar.gz (the run folder without its
# checkpoints: dataset.npz, flights.csv, rollouts.csv, the config; the device returns files, not
# folders). E.g. TAG=warm_ EXTRA="experiment.retrain_from_scratch=false" EXP=hover_drift_paper
# bash benchmarks/hover_height_gpu.sh 1
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/hover_height_gpu}
CAP=${CAP:-540}
EXP=${EXP:-hover_height_paper}
LEVERS=()
if [ "${DRIFT:-0}" = 1 ]; then
  LEVERS=("model.extra_channels=[zrange,vel_x,vel_y]" "model.blind_inputs=[yaw]"
    "model.relative_inputs=[zrange]" cost.drift_weight=3000 cost.height_weight=5000
    cost.vz_weight=500)
fi
TAG=${TAG:-}
read -r -a EXTRA_ARGS <<<"${EXTRA:-}"
mkdir -p "$OUT"
if ls .whl/*.whl >/dev/null 2>&1 && [ ! -d /tmp/site/mujoco ]; then  # not yet installed
  python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl \
    >"$OUT/pip.log" 2>&1 || tail -5 "$OUT/pip.log"
fi
export PYTHONPATH=/tmp/site:$PWD MUJOCO_GL=disable PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null
SEEDS="$*"
[ -z "$SEEDS" ] && SEEDS="0 1 2"
for s in $SEEDS; do
  echo "== seed $s (cap ${CAP}s)"
  t0=$SECONDS
  run="/tmp/hover_height_runs/${TAG}seed$s"
  rm -rf "$run"
  timeout "$CAP" python scripts/learn.py experiment="$EXP" experiment.plots=false \
    progress=false seed="$s" hydra.run.dir="$run" "${LEVERS[@]}" "${EXTRA_ARGS[@]}" \
    >"$OUT/${TAG}seed$s.log" 2>&1
  echo "-- rc $? after $((SECONDS - t0)) s"
  [ -d "$run" ] && tar czf "$OUT/${TAG}seed$s.tar.gz" -C "$(dirname "$run")" \
    --exclude=checkpoints "$(basename "$run")"  # none when learn.py failed before its first rollout
  tail -n 16 "$OUT/${TAG}seed$s.log"
done
