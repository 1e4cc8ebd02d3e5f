# @package _global_
# The CPU default: learns to hover on the simulated Crazyflie in minutes on 2 cores.
# Smaller than the paper (E=3 members of 2x128, N=400 candidates, 5 rollouts of 5 flights);
# experiment=paper runs the paper's sizes (E=5 of 2x250, N=5000, 12 rollouts of 10 flights).
defaults:
  - override /model: pe_small
experiment:
  name: learn_hover
  num_rollouts: 5
  flights_per_rollout: 5
  note: "CPU default: E=3 members of 2x128 and N=400 candidates, 5 rollouts of 5 flights (the paper: E=5 of 2x250, N=5000; use experiment=paper on a GPU)"
planner:
  num_samples: 400
