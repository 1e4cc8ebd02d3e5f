# @package _global_
# Control frequency 75 Hz with the paper's horizon T=9 (Lambert et al. 2019 sec. V).
control:
  name: 75hz
  hz: 75
planner:
  horizon: 9
experiment:
  initial_points: 591
sim:
  physics_hz: 750  # 75 Hz must divide the physics rate, and so must the 250 Hz estimator
