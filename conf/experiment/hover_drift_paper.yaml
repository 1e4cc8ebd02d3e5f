# @package _global_
# experiment=hover_drift at the paper's sizes (a GPU): its planner (MPPI on a model first trained
# on 1600 random-action points, the MPC offset estimate, the velocity estimate's drift term,
# blind yaw, relative height, height terms x5) with the paper's model (E=5 of 2x250), 12
# rollouts of 10 flights and the 10 s cap. MPPI runs 3 refits a plan, so 1700 candidates an
# iteration is the paper's ~5000 model rollouts a plan. The XLA rollout in fp32: the offset
# estimate needs it (planner.offset_rate). benchmarks/hover_height_gpu.sh runs it
# (EXP=hover_drift_paper).
defaults:
  - hover_drift
  - override /model: pe
experiment:
  name: hover_drift_paper
  num_rollouts: 12
  flights_per_rollout: 10
  note: "hover_drift at paper size: E=5 x (250, 250), MPPI 3 x 1700, 1600 random points, velocity estimate, drift term"
sim:
  max_time_s: 10.0
planner:
  num_samples: 1700
  backend: xla
