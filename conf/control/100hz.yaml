# @package _global_
# Control frequency 100 Hz with the paper's horizon T=6 (Lambert et al. 2019 sec. V).
control:
  name: 100hz
  hz: 100
planner:
  horizon: 6
experiment:
  initial_points: 788
