# @package _global_
# Control frequency 25 Hz with the paper's horizon T=12 (Lambert et al. 2019 sec. V).
control:
  name: 25hz
  hz: 25
planner:
  horizon: 12
experiment:
  initial_points: 124
