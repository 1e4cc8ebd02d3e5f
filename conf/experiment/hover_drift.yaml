# @package _global_
# Height hold with the onboard velocity estimate (beyond the paper): experiment=hover_height with
# the Flow v2 deck's fused horizontal velocity (sim/velocity.py: the thrust vector integrated and
# corrected by each optical-flow frame, as the firmware's Kalman filter does) as two more predicted
# state channels, model.extra_channels=[zrange, vel_x, vel_y], and the height-hold cost's drift
# term on it (cost.drift_weight, per (m/s)^2).
# Why: flights of experiment=hover_height end by drifting out of the 4x4 m room; the raw flow as
# a channel (experiment=hover_flow) did not help, its 12-step prediction has no skill.
# The hardware link does not log the estimate yet: fly.py refuses such a model with one line.
defaults:
  - hover_height
experiment:
  name: hover_drift
  note: "height hold + velocity estimate: experiment=hover_height with vel_x, vel_y channels and cost.drift_weight 3000"
model:
  extra_channels: [zrange, vel_x, vel_y]
cost:
  drift_weight: 3000.0
