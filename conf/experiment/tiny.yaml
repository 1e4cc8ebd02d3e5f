# @package _global_
# A tiny end-to-end run for tests and smoke checks: 2 rollouts of 3 flights, N=64, E=2.
defaults:
  - override /model: pe_small
experiment:
  name: tiny
  num_rollouts: 2
  flights_per_rollout: 3
  initial_points: 200
  plots: true
  note: "tiny smoke config: E=2, N=64, 2 rollouts of 3 flights, 2 s cap"
model:
  num_members: 2
  hidden: [32, 32]
planner:
  num_samples: 64
train:
  epochs: 5
  progress: false
sim:
  max_time_s: 2.0
progress: false
