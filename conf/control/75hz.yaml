# @package _global_
# Control frequency 75 Hz with the paper's horizon T=9 (Lambert et al. 2019 sec. V).
control:
  name: 75hz
  hz: 75
planner:
  horizon: 9
experiment:
  initial_points: 591
