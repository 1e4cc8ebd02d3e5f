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
# The fused Pallas rollout (planner.backend=pallas/auto) failed inside the batched flight scan on an
# H100 (shared-memory limit, see benchmarks/RESULTS.md): the experiment flies the XLA rollout.
planner:
  num_samples: 5000
  backend: xla
