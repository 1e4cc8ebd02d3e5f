# @package _global_
# A tiny end-to-end run for tests and smoke checks (about a minute on 2 CPU cores):
# 2 rollouts of 4 flights with a 2 s cap, E=2 members of 2x64, N=128 candidates, 20 epochs.
defaults:
  - override /model: pe_small
experiment:
  name: tiny
  num_rollouts: 2
  flights_per_rollout: 4
  initial_points: 394
  note: "tiny smoke config: E=2 of 2x64, N=128, 2 rollouts of 4 flights, 2 s cap"
model:
  num_members: 2
  hidden: [64, 64]
planner:
  num_samples: 128
train:
  epochs: 20
  progress: false
sim:
  max_time_s: 2.0
progress: false
