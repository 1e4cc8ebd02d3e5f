# @package _global_
# Control frequency 50 Hz with the paper's horizon T=12 (Lambert et al. 2019 sec. V).
control:
  name: 50hz
  hz: 50
planner:
  horizon: 12
experiment:
  initial_points: 394
