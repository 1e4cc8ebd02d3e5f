# @package _global_
# The paper's sizes (Lambert et al. 2019): E=5 ensemble of 2x250, N=5000 candidates, T from
# control/, 12 rollouts of 10 flights, 10 s cap. Meant for a GPU.
defaults:
  - override /model: pe
experiment:
  name: paper
  num_rollouts: 12
  flights_per_rollout: 10
  note: "paper size: E=5 x (250, 250), N=5000"
sim:
  max_time_s: 10.0
# The fused Pallas rollout in bf16 (planner.backend=auto: the kernel on a GPU, the XLA scan
# elsewhere): one launch a control step for the 10 flights. One seed each on one GPU
# (benchmarks/RESULTS.md, 2026-12-22): 46 s wall against 78 s for the XLA fp32 rollout
# (planner.precision=float32 planner.backend=xla), flight times alike (R1-R12 1.08 vs 1.14 s).
planner:
  num_samples: 5000
  precision: bfloat16
  backend: auto
